"""An independent witness of the light model: Tyler's (1958) measured light field in Lake Pend Oreille."""

from __future__ import annotations

import math

import numpy as np



def tyler1958_field(depth_m: float = 4.24) -> dict[str, float]:
    """Tyler's (1958) measured field at one depth, for the field check of the veil.

    Returns ``pi_lh_over_ed`` (pi times the horizontal radiance looking away
    from the sun, azimuth 180 degrees, over the downwelling irradiance
    integrated from his table), ``c`` (his beam attenuation, 1/m), ``kd``
    (from his own E_d at this depth and the next), ``sun_altitude_deg``.
    """
    import warnings

    import jerlov

    def ed_and_table(depth):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the suspect cells lie in the sun's direction, not the horizon
            t = jerlov.tyler1958_radiance(depth)
        tilt = np.radians(t.tilt_deg)
        per_tilt = 2 * np.trapezoid(t.radiance, np.radians(t.azimuth_deg), axis=1)  # symmetric about the sun
        up = tilt <= math.pi / 2  # looking up: light travelling down
        return float(np.trapezoid((per_tilt * np.cos(tilt) * np.sin(tilt))[up], tilt[up])), t

    depths = list(jerlov.TYLER1958_DEPTHS)
    ed, t = ed_and_table(depth_m)
    nxt = depths[min(depths.index(depth_m) + 1, len(depths) - 1)]
    ed2, _ = ed_and_table(nxt)
    horizontal = float(t.radiance[list(t.tilt_deg).index(90.0), -1])
    return {"pi_lh_over_ed": math.pi * horizontal / ed, "c": float(t.beam_attenuation),
            "kd": math.log(ed / ed2) / (nxt - depth_m) if nxt != depth_m else float("nan"),
            "sun_altitude_deg": float(t.sun_altitude_deg)}
