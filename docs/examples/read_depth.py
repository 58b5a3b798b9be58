#!/usr/bin/env python3
"""The median depth of one live frame from pptofd, with the pptof package.

    pip install ./python
    python3 docs/examples/read_depth.py [SOCKET]

SOCKET defaults to $PPTOF_SOCKET, else /run/pptof/pptof.sock. Prints one line of JSON.
"""
import json
import sys

import numpy as np

import pptof

with pptof.connect(sys.argv[1] if len(sys.argv) > 1 else None) as cam:
    frame = cam.grab(1)[0]
valid = frame.validity == 0
print(json.dumps({
    "sequence": frame.sequence,
    "sweep": frame.sweep,
    "shape": list(frame.depth.shape),
    "valid": int(valid.sum()),
    "median_depth_m": float(np.median(frame.depth[valid])) if valid.any() else None,
    "points": len(frame.points()),
}))
