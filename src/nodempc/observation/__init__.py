"""What a controller is shown of the plant (``model``): the observation model, its per-episode streams and the adapter
that hands a controller observations instead of states. A wing beside the plant's; params.yaml's ``observe`` builds one
(``config.ObserveParams``), so that like ``plants`` every stage of ``dvc repro`` depends on it."""

from nodempc.observation.model import DIMS, KINDS, ObservationModel, ObservationStream, Observed, angles, features

__all__ = ["DIMS", "KINDS", "ObservationModel", "ObservationStream", "Observed", "angles", "features"]
