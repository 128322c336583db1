"""Orchestration: what runs many trainings or reads their results (evaluate, sweep, tune, report, ui, demo).
It builds on ``rma3c_ray.runs`` (one training run) and is used only by ``rma3c_ray.cli``."""
