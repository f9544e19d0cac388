"""Camera calibration: board detection, intrinsics, world extrinsics, the contract's JSON."""
