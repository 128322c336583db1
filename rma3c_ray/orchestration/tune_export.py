"""``rma3c-ray tune --export``: a study's best configuration as a sweep file (``orchestration.search``)."""

from __future__ import annotations

from pathlib import Path

import yaml

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.spec import parse_spec


def export_sweep(path: str, algo: str, env: str, episodes: int, params: dict, study: str,
                 train_mode: str | None = None, attacks: list | None = None) -> str:
    """Write the best configuration as a sweep file (10 seeds, the paper's evaluation), validated on the way;
    trained clean and w/ N, or only as the study trained (``train_mode``) when it trained under noise; a
    worst-case study's ``attacks`` join the clean test (what it was tuned on)."""
    name = f"best-{study}".replace(".", "-")[:64]
    clean = {k: (float(v) if isinstance(v, float) else v) for k, v in params.items()}
    d = clean.pop("d", None)  # a sweep sets the budget itself (its own field), not as an algorithm setting
    data = {"name": name, "description": f"best configuration of Optuna study {study}",
            "algorithms": [algo], "tasks": [env], "seeds": 10,
            "train_modes": [train_mode] if train_mode not in (None, "none") else ["none", "noise"],
            "episodes": episodes, **({"d": d} if d is not None else {}), "algo_settings": {algo: clean},
            **({"eval": {"modes": ["none", *attacks]}} if attacks else {})}
    parse_spec(data, path)
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        tmp.write_text(f"# exported by rma3c-ray tune from study {study}\n" + yaml.safe_dump(data, sort_keys=False))
        tmp.replace(p)
    except OSError as e:
        raise UserError(f"cannot write {path}: {e.strerror}") from None
    return str(p)
