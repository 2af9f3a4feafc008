"""What a controller is shown of the plant (``model``): the observation model, its per-episode streams and the adapter
that hands a controller observations instead of states. A wing beside the plant's, outside ``plants`` (a folder every
stage of ``dvc repro`` depends on) while the default pipeline reads full states."""

from nodempc.observation.model import DIMS, KINDS, ObservationModel, ObservationStream, Observed, angles, features

__all__ = ["DIMS", "KINDS", "ObservationModel", "ObservationStream", "Observed", "angles", "features"]
