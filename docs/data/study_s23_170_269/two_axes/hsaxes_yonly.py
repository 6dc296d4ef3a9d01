"""hsaxes.py with the progress test on the insert axis (y) only: which axis makes the two-axis collisions?"""
import numpy as np
import teleprim.sharing.agents as A
orig = A.band_segments
def only_y(band, follow, circular, **kw):
    f = np.array(follow, bool).copy()
    f[0] = False; f[2] = False
    return orig(band, f, circular, **kw)
A.band_segments = only_y
exec(open("hsaxes.py").read())
