"""The MLflow pyfunc of a defonet generator, as code: `defonet.tracking.models` logs this file
(MLflow's models-from-code), not a pickled object, and the exported `generator.pt` beside it as
the model's artifact. Loading the model runs this file and opens the artifact with
`load_generator` (`weights_only`): nothing is unpickled.

predict({"occupancy": (B, R, R, R) input grids, "condition": (B, n_fields) raw condition rows})
→ the primary output (B, R, R, R): TSDF (voxels) or occupancy probability.
"""

from __future__ import annotations

import mlflow.models
import mlflow.pyfunc
import numpy as np

from defonet.tracking.models import CHECKPOINT_ARTIFACT


class DefonetGenerator(mlflow.pyfunc.PythonModel):
    # MLflow's type hints describe a list, a DataFrame or one array, not this model's dict of
    # two tensors, which its logged signature (two TensorSpecs) describes and checks instead.
    # MLflow's own opt-out of hint-based validation (its ChatModel sets it): without it, it
    # warns about the missing hint each time this file runs.
    _skip_type_hint_validation = True

    def load_context(self, context):
        from defonet.models.checkpoint import load_generator

        self.loaded = load_generator(context.artifacts[CHECKPOINT_ARTIFACT])

    def predict(self, context, model_input, params=None):
        grids = np.asarray(model_input["occupancy"]) > 0.5
        return self.loaded.predict(grids, np.asarray(model_input["condition"], np.float64))


mlflow.models.set_model(DefonetGenerator())
