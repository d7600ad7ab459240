"""Motor gear rotations <-> SI conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_bridge.c4g.packets import InitPacketError
from robot_bridge.c4g.units import JointScales, deg_to_motor, motor_to_deg


def test_formula_hand_computed():
    """A position of 110 rot, TxRate 100, calib 10: 110*360/100 - 10*360/100 = 360 deg."""
    assert motor_to_deg(110.0, 100.0, 10.0) == pytest.approx(360.0)
    assert motor_to_deg(35.0, 150.0, 5.0) == pytest.approx(72.0)
    assert deg_to_motor(72.0, 150.0, 5.0) == pytest.approx(35.0)


def test_scales_hand_computed():
    """Revolute: 35 rot, TxRate 150, calib 5 -> 72 deg; track: 30 rot, TxRate 10, 0.2 m/rev."""
    s = JointScales.build([10.0, 150.0], [0.0, 5.0], [True, False], 0.2)
    q = s.to_si([30.0, 35.0])
    assert q[0] == pytest.approx(30.0 / 10.0 * 0.2)  # 0.6 m
    assert q[1] == pytest.approx(math.radians(72.0))
    assert s.rate_to_si([10.0, 150.0]) == pytest.approx([0.2, 2 * math.pi])


def test_round_trip():
    """to_si(to_motor(q)) == q for every joint, positions and rates."""
    rng = np.random.default_rng(0)
    s = JointScales.build([10, 147, 153, 141, 80, 80, 50], rng.normal(size=7) * 10,
                          [True] + [False] * 6, 0.2)
    q = rng.uniform(-3, 3, size=7)
    np.testing.assert_allclose(s.to_si(s.to_motor(q)), q, atol=1e-12)
    np.testing.assert_allclose(s.rate_to_si(s.rate_to_motor(q)), q, atol=1e-12)


@pytest.mark.parametrize("tx", [0.0, -1.0, math.nan])
def test_bad_tx_rate(tx):
    """A zero, negative or NaN TxRate is refused."""
    with pytest.raises(InitPacketError):
        JointScales.build([tx], [0.0], [False], 0.2)
