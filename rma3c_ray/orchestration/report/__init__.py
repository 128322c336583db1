"""``rma3c-ray report SWEEP``: paper-style tables, statistics and plots of a sweep, read back from MLflow.

Public API: :func:`build_report`, :func:`resolve_sweep`, :func:`add_report_parser`. MLflow, scipy and
matplotlib are imported only when a report is built, so adding the parser stays cheap.
"""

from __future__ import annotations

import logging
from pathlib import Path

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.report.build import build_merged_report as _merged
from rma3c_ray.orchestration.report.build import build_report as _build
from rma3c_ray.orchestration.report.data import resolve_sweep

__all__ = ["build_report", "build_merged_report", "resolve_sweep", "add_report_parser"]


def build_report(sweep: dict, out_dir: str | Path, tracking_uri: str | None = None, log=print) -> dict:
    """Write the report of ``sweep`` (the dict from :func:`resolve_sweep`) into ``out_dir``, log every file to
    the sweep's parent MLflow run (artifact path ``report``); returns {"files": [...], "tables": {...}, ...}."""
    return _build(sweep, out_dir, tracking_uri=tracking_uri, log=log)


def build_merged_report(paths: list[str], out_dir: str | Path, log=print) -> dict:
    """The report of several chunks of one sweep, from their reports' ``trials.json`` (no MLflow needed)."""
    return _merged(paths, out_dir, log=log)


def add_report_parser(sub) -> None:
    p = sub.add_parser("report", help="tables, statistics and plots of a sweep, read back from MLflow")
    p.add_argument("sweep", metavar="SWEEP", nargs="?",
                   help="sweep output directory (holds sweep.json) or the sweep YAML file")
    p.add_argument("--merge", nargs="+", metavar="TRIALS_JSON", default=None,
                   help="instead of SWEEP: the trials.json of earlier reports of chunks of one sweep (sweep --seeds), "
                        "or their report directories; writes the whole sweep's report from them (needs --out)")
    p.add_argument("--out", default=None, help="output directory (default: <sweep dir>/report)")
    p.add_argument("--sweeps-out", default="sweeps_out",
                   help="where sweep outputs live, to find a sweep given by its YAML file (default: sweeps_out)")
    p.add_argument("--tracking-uri", default=None, help="MLflow store (default: the one in sweep.json)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if args.merge is not None:
        if args.sweep is not None or args.tracking_uri is not None:
            raise UserError("--merge reads the chunks' trials.json: give no SWEEP and no --tracking-uri with it")
        if args.out is None:
            raise UserError("--merge needs --out (where the merged report goes)")
        result = build_merged_report(args.merge, Path(args.out), log=lambda msg: print(msg, flush=True))
        print(f"merged report: {Path(args.out) / 'report.md'} ({len(result['files'])} files)", flush=True)
        return 0
    if args.sweep is None:
        raise UserError("give SWEEP (a sweep output directory or its YAML file), or --merge TRIALS_JSON ...")
    sweep = resolve_sweep(args.sweep, sweeps_out=args.sweeps_out)
    out = Path(args.out) if args.out else Path(sweep["dir"]) / "report"
    result = build_report(sweep, out, tracking_uri=args.tracking_uri,
                          log=lambda msg: print(msg, flush=True))
    print(f"report of sweep {sweep['name']!r}: {out / 'report.md'} ({len(result['files'])} files)", flush=True)
    return 0
