"""The family's TorchLearner: one update round per call, all agents batched. The round is the learner's
update rule (``UPDATE_RULE``, a class of the algorithm's ``update_rule.py``: MADDPG's here; M3DDPG's and
RMA3C's learners name theirs); the math lives in ``rma3c_ray.algorithms.core`` (pure tensor functions,
unit-tested). This class owns optimizers, devices and RLlib's bookkeeping."""

from __future__ import annotations

import math

import torch
from ray.rllib.core.learner.torch.torch_learner import TorchLearner

from rma3c_ray.algorithms.common.perturbers import build_perturber
from rma3c_ray.algorithms.core import UpdateConfig, bf16_unsupported
from rma3c_ray.algorithms.maddpg.module import MODULE_ID
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate
from rma3c_ray.errors import NumericalFault, UserError


class MADDPGTorchLearner(TorchLearner):
    UPDATE_RULE: type[MADDPGUpdate] = MADDPGUpdate  # the hook: a variant's learner names its rule class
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
        self.update_cfg = self._update_config()
        self.update_rule = self.UPDATE_RULE(self.update_cfg)
        self._set_precision(self.module[MODULE_ID].nets, cfg.precision)
        self.perturber = build_perturber(cfg, self.module[MODULE_ID].nets, device=self._device)
        self.generator = torch.Generator(device=self._device)
        self.generator.manual_seed(int(cfg.seed or 0) + 7919)
        self._last_metrics: dict = {}
        self._num_updates = 0

    def _set_precision(self, nets, precision: str) -> None:
        """The learner's matmul precision (the config validated it on the driver; checked again here, where the
        learner actually runs, which on a cluster may be another machine)."""
        if precision != "fp32":
            why = bf16_unsupported(self._device)
            if why is not None:
                raise UserError(f"precision {precision} refused on this learner: {why}; use precision fp32")
        nets.set_precision(precision)

    def set_budget(self, d: float) -> bool:
        """The budget d of the rule's perturbation from now on (RMA3C's budget ramp)."""
        self.update_cfg.d = float(d)
        return True

    def _update_config(self) -> UpdateConfig:
        """The rule's settings: the config's settings dataclass (``rule_settings()``). A config whose settings
        lack what the rule reads (a config whose learner runs another algorithm's rule) is refused rather than
        trained."""
        cfg = self.config.rule_settings()
        if not isinstance(cfg, self.UPDATE_RULE.SETTINGS):
            raise ValueError(f"{type(self).__name__} runs {self.UPDATE_RULE.__name__}, which reads "
                             f"{self.UPDATE_RULE.SETTINGS.__name__}, but the config's settings are "
                             f"{type(cfg).__name__}: its get_default_learner_class must return the learner of "
                             f"its own algorithm")
        return cfg

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        raise NotImplementedError("the family's losses are in core.losses; _update runs the whole round")

    def _update(self, batch):
        nets = self.module[MODULE_ID].nets
        data = batch[MODULE_ID]
        tensors = {k: data[k] for k in ("obs", "actions", "rewards", "next_obs")}
        tensors["dones"] = data["terminateds"]
        opts = {name: self.get_optimizer(MODULE_ID, name) for name in self.OPTIMIZERS}
        metrics = self.update_rule.round(nets, opts, tensors, perturber=self.perturber, generator=self.generator)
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
