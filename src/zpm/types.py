"""Type aliases shared by the zpm modules."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["FloatArray"]

#: A NumPy array of float64 (states, times, matrices, ...).
FloatArray = NDArray[np.float64]
