import numpy as np

from policies.path_tracking import s_curve, track


def test_the_tracker_turns_into_a_curve_at_once():
    """At the entry of a tight S (a late goal at cruise speed) the steering has
    the sign of the curve: an earlier law turned the other way first."""
    for dv in (-6.2, -2.0, 2.0, 6.2):
        u, v = s_curve(52.3, 1.75, 64.6, 1.75 + dv, 9.0)
        start = np.array([u[1], v[1]])                       # where the S begins, heading along the road
        steer = track(np.column_stack([u, v]), start, 0.0, preview=2.1)
        assert np.sign(steer) == np.sign(dv), (dv, steer)
    straight = np.array([[0.0, 0.0], [50.0, 0.0]])          # on a straight: steer back to the line
    assert track(straight, np.array([10.0, 0.5]), 0.0) < 0 < track(straight, np.array([10.0, -0.5]), 0.0)
    assert abs(track(straight, np.array([10.0, 0.0]), 0.0)) < 1e-9
