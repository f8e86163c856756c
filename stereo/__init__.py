"""Stereo stage: rig calibration, rectification, SGBM disparities, fused person clouds."""
