"""Controller service: the 2 ms loop, visual servoing (4)-(7), partitioned catching (12)-(15)."""
