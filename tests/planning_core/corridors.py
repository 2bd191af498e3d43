"""Small hand-made corridors shared by the QP, SOCP and MIQP tests (metres)."""

import numpy as np


def box(lo, hi):
    """The axis-aligned box [lo, hi] as (A (6, 3), b (6,)) with unit rows."""
    A = np.vstack((np.eye(3), -np.eye(3)))
    return A, np.concatenate((np.asarray(hi, float), -np.asarray(lo, float)))


#: a straight 10 m flight through two wide boxes: the free minimum-jerk curve is feasible
START = np.array([0.0, 0.0, 0.0])
GOAL = np.array([10.0, 0.0, 0.0])
WIDE = [box([-2, -5, -5], [6, 5, 5]), box([4, -5, -5], [12, 5, 5])]

#: an L-shaped corridor: the straight quintic would cut its corner
L_BOXES = [box([0, 0, 0], [10, 2, 2]), box([8, 0, 0], [10, 10, 2])]
L_START = np.array([1.0, 1.0, 1.0])
L_GOAL = np.array([9.0, 9.0, 1.0])
