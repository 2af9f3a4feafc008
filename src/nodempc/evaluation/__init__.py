"""Evaluation: open-loop prediction horizons at the data's step (``horizon``) and queried at any step (``continuous``)."""
