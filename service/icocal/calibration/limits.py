"""When the data cannot determine a fit: the limits the fit applies."""

from __future__ import annotations

# Above this equilibrated condition number of J^T W J some parameter combination is
# not determined by the data. Measured with icocal.calibration.synthetic: a full
# sphere gives 2.6, 20 face means 2.5, the worst 12-of-20 face subset (full
# model) 450, a dense hemisphere 300-380, a 75-degree cap 1.6e3 at the start and
# 5e7 after LM has wandered off; the limit separates those.
DIVERSITY_CONDITION_LIMIT = 1e3
# Smallest / largest eigenvalue of the sample covariance below which the samples
# lie in one plane (a plane with 2 uT noise on 32 uT gives 4e-4, a 45-degree cap
# 0.03, a full sphere through scales 0.5..2 at least 0.03).
PLANAR_COVARIANCE_RATIO = 1e-2
