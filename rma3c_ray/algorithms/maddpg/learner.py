"""The family's TorchLearner: one update round (critic step, actor step(s), adversary steps for RMA3C,
polyak) per call, all agents batched. The math lives in ``rma3c_ray.algorithms.core`` (pure tensor
functions, unit-tested); this class owns optimizers, devices and RLlib's bookkeeping."""

from __future__ import annotations

import math

import torch
from ray.rllib.core.learner.torch.torch_learner import TorchLearner

from rma3c_ray.algorithms.core import UpdateConfig, update_round
from rma3c_ray.algorithms.maddpg.module import MODULE_ID
from rma3c_ray.errors import NumericalFault


class MADDPGTorchLearner(TorchLearner):
    # optimizer name -> (attribute of JointNets, config attribute with its learning rate)
    OPTIMIZERS = {"critic": ("critics", "critic_lr"), "actor": ("actors", "actor_lr")}

    def configure_optimizers_for_module(self, module_id, config=None):
        nets = self.module[module_id].nets
        for name, (attr, lr_attr) in self.OPTIMIZERS.items():
            params = list(getattr(nets, attr).parameters())
            self.register_optimizer(module_id=module_id, optimizer_name=name,
                                    optimizer=torch.optim.Adam(params, **self._adam_kwargs()), params=params,
                                    lr_or_lr_schedule=getattr(self.config, lr_attr))

    def _adam_kwargs(self) -> dict:
        # fused Adam: one kernel for all stacked parameters (equal math, measured faster on CPU)
        return {"fused": True} if self._device is None or str(self._device).startswith(("cpu", "cuda")) else {}

    def build(self) -> None:
        super().build()
        cfg = self.config
        self.update_cfg = UpdateConfig(**cfg.update_kwargs())
        self.perturber = self._make_perturber()
        self.generator = torch.Generator(device=self._device)
        self.generator.manual_seed(int(cfg.seed or 0) + 7919)
        self._last_metrics: dict = {}
        self._num_updates = 0

    def _make_perturber(self):
        """The fixed training perturbation of a baseline ("w/ N", "w/ chi*"); None for RMA3C / none."""
        from rma3c_ray.algorithms.common.perturbers import build_perturber

        return build_perturber(self.config, self.module[MODULE_ID].nets, device=self._device)

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        raise NotImplementedError("the family's losses are in core.losses; _update runs the whole round")

    def _update(self, batch):
        nets = self.module[MODULE_ID].nets
        data = batch[MODULE_ID]
        tensors = {k: data[k] for k in ("obs", "actions", "rewards", "next_obs")}
        tensors["dones"] = data["terminateds"]
        opts = {name: self.get_optimizer(MODULE_ID, name) for name in self.OPTIMIZERS}
        metrics = update_round(nets, opts, tensors, self.update_cfg, perturber=self.perturber,
                               generator=self.generator)
        bad = [k for k, v in metrics.items() if not math.isfinite(v)]
        if bad:
            raise NumericalFault(f"non-finite {', '.join(bad)} in update {self._num_updates + 1}")
        self._num_updates += 1
        self._last_metrics = metrics
        return {}, {}, {}

    def pop_metrics(self) -> dict:
        """Metrics of the most recent update round (fetched by the algorithm once per iteration)."""
        out, self._last_metrics = self._last_metrics, {}
        return out
