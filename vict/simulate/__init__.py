"""Synthetic specimens: sinonasal phantom CT, surgical stages, endoscopic video, landmarks."""
