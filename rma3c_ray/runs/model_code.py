"""The MLflow model of a trained policy (models from code: MLflow runs this file when it loads the model, so
nothing is unpickled but the weights, with torch's ``weights_only``). Logged by ``runs.models.log_models``.

Input: a dict of float32 arrays, one per agent, (rows, obs_dim of the agent). Output, as the model's
``output``: ``policy``: the actors' action probabilities (rows, act_dim) per agent; ``adversary``: the perturbed
observations rho_i = o_i + d tanh(chi_i(o_i)) per agent (parameter ``d``, default the training budget)."""

from __future__ import annotations

import json

import mlflow
import numpy as np
import torch
from mlflow.models import set_model


class PolicyModel(mlflow.pyfunc.PythonModel):
    def load_context(self, context):
        # deferred: MLflow runs this file as the model's code; these load with the model
        from rma3c_ray.algorithms import get_algorithm
        from rma3c_ray.checkpoints import sha256_file

        with open(context.artifacts["config"]) as f:
            cfg = json.load(f)
        path = context.artifacts["policy"]
        if sha256_file(path) != cfg.get("policy_sha256"):
            raise ValueError(f"{path} does not match the sha256 this model records: refused")
        blob = torch.load(path, map_location="cpu", weights_only=True)
        self.output = cfg.get("output", "policy")
        self.policy = get_algorithm(blob["meta"]["algo"]).inference_policy(blob)


def _predict(self, context, model_input, params=None):
    pol = self.policy
    missing = [a for a in pol.agents if a not in model_input]
    if missing:
        raise ValueError(f"model input needs one array per agent {pol.agents}; missing {missing}")
    obs = [np.asarray(model_input[a], np.float32) for a in pol.agents]
    out = pol.perturbed(obs, (params or {}).get("d")) if self.output == "adversary" else pol.action_probs(obs)
    return dict(zip(pol.agents, out))


# set after the class is made: MLflow inspects a predict defined in the class body for type hints and warns on
# every load that it has none (its hints know no dict of arrays; the logged signature does the validation)
PolicyModel.predict = _predict
set_model(PolicyModel())
