"""Declarative sweeps: spec files (``spec``) and their execution on Ray Tune with MLflow tracking (``run``)."""

from rma3c_ray.orchestration.sweep.spec import SweepSpec, Trial, load_spec, parse_spec

__all__ = ["SweepSpec", "Trial", "load_spec", "parse_spec"]
