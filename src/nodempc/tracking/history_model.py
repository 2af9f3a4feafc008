"""What MLflow stores as each registered observation-history model's code ("models from code")."""

import mlflow

from nodempc.tracking.pyfuncs import HistoryPyfunc

mlflow.models.set_model(HistoryPyfunc())
