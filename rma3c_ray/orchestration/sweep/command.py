"""``rma3c-ray sweep``'s command line: its parser and the command, over ``run.run_sweep``."""

from __future__ import annotations

import os
import sys

from rma3c_ray.argtypes import add_json_flag, name_list, print_result, seed_list
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.sweep.jobs import alive_node_cpus, check_placement
from rma3c_ray.orchestration.sweep.run import chi_copies, run_sweep, sweep_source
from rma3c_ray.orchestration.sweep.spec import select_chunk
from rma3c_ray.orchestration.sweep.state import CHI_DIR, DEFAULT_OUT, DEFAULT_SCRATCH
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.tracking import DEFAULT_TRACKING_URI, TRACKING_ENV


def add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a sweep file's trials on a Ray cluster (Ray Tune), tracked in MLflow")
    p.add_argument("file", help="sweep YAML (see sweeps/); with --resume also a started sweep's directory")
    p.add_argument("--address", default=None, help="Ray cluster: auto | host:port | ray://host:port (default: local)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep (finished jobs are kept)")
    p.add_argument("--out", default=None, help=f"parent of the sweep's output directory (default {DEFAULT_OUT})")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI}; --resume: the sweep's "
                        f"own; one with a password: give it in ${TRACKING_ENV}, not here, where ps shows it)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local cluster (default: all)")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="S,S,...",
                   help="run only these seeds of the file: a chunk of a sweep too long for one sitting; the chunks' "
                        "reports combine with 'rma3c-ray report --merge' (a --resume keeps the chunk)")
    p.add_argument("--groups", type=name_list, default=None, metavar="G,G,...",
                   help="run only these groups of the file (a chunk, as --seeds; with its chi* tests' chi_group)")
    p.add_argument("--no-shared-fs", action="store_true", default=None,
                   help="the nodes share no filesystem: jobs work in node-local --scratch and pass checkpoints, "
                        "policies and results through the MLflow server (needs an http tracking URI with an "
                        "artifact store; cluster/README.md); a --resume keeps the mode")
    p.add_argument("--trust-store", action="store_true",
                   help="--no-shared-fs: restore trials' run directories from the MLflow store without a checkpoint "
                        "signing key ($RMA3C_RAY_CHECKPOINT_KEY on every node): their checkpoints are pickles, so "
                        "whoever can write to the store could run code on the nodes")
    p.add_argument("--scratch", default=None,
                   help=f"--no-shared-fs: each node's working directory (default {DEFAULT_SCRATCH})")
    p.add_argument("--chi-from", metavar="DIR", default=None,
                   help=f"take chi* for the trials whose chi group this chunk does not run from DIR/<RMA3C trial "
                        f"key>/ (an earlier chunk's <sweep dir>/{CHI_DIR}/, e.g. committed); a --resume keeps it")
    p.add_argument("--train-chi", action="store_true",
                   help="train the chi* sources this chunk's chi* tests need and --chi-from does not hold (the chi "
                        "group's RMA3C trials of its seeds), for their adversaries only: no tests, not reported, "
                        "so the chunk merges with the chunk that reported them; a --resume keeps it")
    p.add_argument("--check", action="store_true", help="validate the file and list its trials; run nothing")
    p.add_argument("--quiet", action="store_true")
    add_json_flag(p)
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(a) -> int:
    if a.num_cpus is not None and a.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {a.num_cpus}")
    if a.check:
        spec = select_chunk(sweep_source(a.file, a.out, True)[0], a.seeds, a.groups,
                            frozenset(chi_copies(a.chi_from)), a.train_chi)
        for t in spec.trials:
            tests = "for its chi* adversaries only, no tests" if t.chi_only else f"eval {', '.join(t.eval_modes)}"
            trains = f"the training of {t.trained_by}" if t.trained_by else f"{t.episodes} episodes"
            print(f"{t.key}: {trains}, {tests}")
        for what, why in spec.skipped:
            print(f"skipped {what}: {why}")
        shared = sum(bool(t.trained_by) for t in spec.trials)
        print(f"{len(spec.trials) - shared} trainings" + (f" ({shared} more trials tested on another group's "
                                                           f"identical training)" if shared else ""))
        # what the jobs' placement groups need against the cluster named (--address) or this machine's CPUs
        if a.address:
            init_ray(a.address, None)
            nodes = alive_node_cpus()
        else:
            nodes = [float(a.num_cpus or os.cpu_count() or 1)]
        check_placement(spec, nodes)
        return 0
    summary = run_sweep(a.file, out=a.out, address=a.address, resume=a.resume, tracking_uri=a.tracking_uri,
                        num_cpus=a.num_cpus, quiet=a.quiet, seeds=a.seeds, groups=a.groups,
                        no_shared_fs=a.no_shared_fs, scratch=a.scratch, chi_from=a.chi_from,
                        train_chi=a.train_chi, trust_store=a.trust_store)
    print_result(summary)
    if summary["status"] != "FINISHED":
        print(f"rma3c-ray: error: sweep unfinished: {summary['trainings_failed']} training(s), "
              f"{summary['evaluations_missing']} evaluation(s) missing; rerun with --resume", file=sys.stderr)
        return 1
    return 0
