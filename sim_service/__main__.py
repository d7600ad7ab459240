"""``python -m sim_service``: the MuJoCo simulator service."""

import sys

from sim_service.node import main

if __name__ == "__main__":
    sys.exit(main())
