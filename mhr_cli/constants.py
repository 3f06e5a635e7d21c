"""Numbers and names the whole project agrees on, each defined once."""
from __future__ import annotations

__version__ = "0.1.0"
GENERATOR = f"mhr {__version__}"   # what files say wrote them

JOINT_CHANNELS = ("tx", "ty", "tz", "rx", "ry", "rz", "sc")   # Momentum's joint parameters, in order
PARAMS_PER_JOINT = len(JOINT_CHANNELS)

NUM_IDENTITY = 45          # the first blendshape channels of an MHR FBX are identity, the rest expression
LODS = tuple(range(7))     # MHR's levels of detail
DEFAULT_LOD = 1
LOD_VERTEX_COUNTS = {0: 73639, 1: 18439, 2: 10661, 3: 4899, 4: 2461, 5: 971, 6: 595}   # the official release
LOD1_VERTICES = LOD_VERTEX_COUNTS[1]   # MHR's masks and SMPL mappings are given on LOD1

EULER_ORDERS = ("ZXY", "XYZ", "XZY", "YXZ", "YZX", "ZYX")   # Tait-Bryan orders Euler-channel writers take (BVH)
LENGTH_UNITS = ("cm", "m")   # the length units a writer may be asked for (--units)

CORRECTIVE_FIRST_JOINT = 2  # joints 0 (body_world) and 1 (root) place the body; they drive no corrective

# Frame rates are within [MIN_FPS, MAX_FPS] everywhere one is accepted: a positive rate far below a
# frame per thousand seconds gives key times that float32 files (glTF, USD) cannot hold.
MIN_FPS = 1e-3
MAX_FPS = 1000.0


def fps_ok(fps: float) -> bool:
    """A frame rate the tool accepts: finite, in [0.001, 1000]."""
    return fps == fps and MIN_FPS <= fps <= MAX_FPS
