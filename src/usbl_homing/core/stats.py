"""Statistics the campaign tables and reports share."""

import math


def success_interval(k, n, z=1.959963984540054):
    """Wilson score interval for a success rate k/n (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends, free of rounding
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)
