"""``rma3c-ray report SWEEP``: paper-style tables, statistics and plots of a sweep, read back from MLflow.

Public API: :func:`build_report`, :func:`resolve_sweep`, :func:`add_report_parser`. MLflow, scipy and
matplotlib are imported only when a report is built, so adding the parser stays cheap.
"""

from __future__ import annotations

from pathlib import Path

from rma3c_ray.orchestration.report.data import resolve_sweep

__all__ = ["build_report", "resolve_sweep", "add_report_parser"]


def build_report(sweep: dict, out_dir: str | Path, tracking_uri: str | None = None, log=print) -> dict:
    """Write the report of ``sweep`` (the dict from :func:`resolve_sweep`) into ``out_dir``, log every file to
    the sweep's parent MLflow run (artifact path ``report``); returns {"files": [...], "tables": {...}, ...}."""
    from rma3c_ray.orchestration.report.build import build_report as _build

    return _build(sweep, out_dir, tracking_uri=tracking_uri, log=log)


def add_report_parser(sub) -> None:
    p = sub.add_parser("report", help="tables, statistics and plots of a sweep, read back from MLflow")
    p.add_argument("sweep", metavar="SWEEP", help="sweep output directory (holds sweep.json) or the sweep YAML file")
    p.add_argument("--out", default=None, help="output directory (default: <sweep dir>/report)")
    p.add_argument("--sweeps-out", default="sweeps_out",
                   help="where sweep outputs live, to find a sweep given by its YAML file (default: sweeps_out)")
    p.add_argument("--tracking-uri", default=None, help="MLflow store (default: the one in sweep.json)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    import logging

    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.ERROR)
    sweep = resolve_sweep(args.sweep, sweeps_out=args.sweeps_out)
    out = Path(args.out) if args.out else Path(sweep["dir"]) / "report"
    result = build_report(sweep, out, tracking_uri=args.tracking_uri,
                          log=lambda msg: print(msg, flush=True))
    print(f"report of sweep {sweep['name']!r}: {out / 'report.md'} ({len(result['files'])} files)", flush=True)
    return 0
