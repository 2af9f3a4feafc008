"""What MLflow stores as each registered model's code ("models from code", no pickled object): the pyfunc
wrapper of a nodempc checkpoint (``nodempc.tracking.registry``)."""

import mlflow

from nodempc.tracking.registry import TransitionPyfunc

mlflow.models.set_model(TransitionPyfunc())
