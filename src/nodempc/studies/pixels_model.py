"""What MLflow stores as each registered pixels model's code ("models from code"): ``nodempc.studies.pixels_pyfunc``'s wrapper."""

import mlflow

from nodempc.studies.pixels_pyfunc import FramePyfunc

mlflow.models.set_model(FramePyfunc())
