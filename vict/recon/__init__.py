"""Reconstruction from monocular endoscopic video: frames, structure from motion, NeRF, fusion."""
