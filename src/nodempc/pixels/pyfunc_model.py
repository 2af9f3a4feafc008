"""What MLflow stores as each registered pixels model's code ("models from code"): ``nodempc.pixels.pyfunc``'s wrapper."""

import mlflow

from nodempc.pixels.pyfunc import FramePyfunc

mlflow.models.set_model(FramePyfunc())
