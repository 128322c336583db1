"""What a run sends to MLflow: its metrics, after the checkpoint that holds them, and its artifacts (the final
checkpoint without the replay buffer, the training curve)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import mlflow
from mlflow.entities import Metric

WINDOW = 1000  # the paper's training figure: mean return of the last 1000 episodes
WINDOW_FILE = "train_window.json"
PENDING_FILE = "pending_metrics.json"  # the metrics of the iterations a checkpoint holds, until MLflow has them
BATCH = 1000  # MLflow's limit of metrics per log_batch


class MetricLog:
    """Metrics reach MLflow after the checkpoint that holds their iteration is written, and that checkpoint
    keeps them too (``pending``, saved as ``PENDING_FILE``): a run killed anywhere and resumed logs each
    iteration exactly once (no duplicate: the iterations after the checkpoint were never logged; no gap: what
    the kill left unlogged is sent on resume, ``send_unsent``)."""

    def __init__(self, client, run_id: str):
        self.client, self.run_id = client, run_id
        self.pending: list = []  # [step, {metric: value}]
        self.snapshot: str | None = None  # the checkpoint the run's last snapshot holds (runs.transport)

    def add(self, step: int, metrics: dict) -> None:
        self.pending.append([step, metrics])

    def flush(self) -> None:
        ts = int(time.time() * 1000)
        ms = [Metric(k, v, ts, step) for step, m in self.pending for k, v in m.items()]
        for i in range(0, len(ms), BATCH):
            self.client.log_batch(self.run_id, metrics=ms[i:i + BATCH])
        self.pending.clear()

    def send_unsent(self, unsent: list) -> None:
        """The pending metrics of the checkpoint a run resumes from: each metric from the step after the last
        one MLflow holds."""
        if not unsent:
            return
        logged = {k: max((h.step for h in self.client.get_metric_history(self.run_id, k)), default=0)
                  for k in {k for _, m in unsent for k in m}}
        self.pending.extend([step, {k: v for k, v in m.items() if step > logged[k]}] for step, m in unsent)
        self.flush()


def log_checkpoint(path: Path, leave_out: tuple = ("replay_buffer.npz", "policy.pt")) -> None:
    """The checkpoint as an MLflow artifact, without the replay buffer (it stays in the run directory) and
    without policy.pt (each logged model carries it; MANIFEST.json records its sha256)."""
    for f in sorted(path.rglob("*")):
        if f.is_file() and f.name not in leave_out:
            rel = f.parent.relative_to(path)
            mlflow.log_artifact(
                str(f), artifact_path=str(Path("checkpoint") / rel) if str(rel) != "." else "checkpoint"
            )


def log_curve(client, run_id: str, title: str) -> None:
    """Training curve (return vs episodes, read back from the run's metric history) as a PNG artifact."""
    # matplotlib only here, once a run ends: its Agg backend is chosen before pyplot is imported
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: matplotlib is slow to import

    ret = {m.step: m.value for m in client.get_metric_history(run_id, "episode_return_mean")}
    eps = {m.step: m.value for m in client.get_metric_history(run_id, "episodes_lifetime")}
    steps = sorted(set(ret) & set(eps))
    if not steps:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([eps[s] for s in steps], [ret[s] for s in steps], lw=1)
    ax.set(xlabel="training episodes", ylabel="episode return (sum over agents)", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "training_curve.png"
        fig.savefig(path, dpi=90)
        mlflow.log_artifact(str(path), artifact_path="plots")
    plt.close(fig)
