"""SMPL, SMPL+H and SMPL-X in numpy: model files, motion files, the forward pass, fitting, conversion to/from MHR."""
