"""Physical constants every layer shares (a leaf module: it imports nothing of icocal)."""

from __future__ import annotations

# Conventional standard gravity, m/s^2 (CGPM 1901; ISO 80000-3). The MPU-9255's
# accelerometer sensitivity (LSB/g) and the default accelerometer reference use it.
STANDARD_GRAVITY = 9.80665
