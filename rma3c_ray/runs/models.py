"""Trained policies as MLflow models: logged by every finished training, registered and aliased by
``rma3c-ray register``, and usable wherever a policy or chi* source is asked for as ``models:/<name>@<alias>``,
``models:/<name>/<version>`` or ``models:/<model id>``.

Each run logs ``policy`` (observations of all agents in, the actors' action probabilities out) and, when the
policy has adversaries (RMA3C), ``adversary`` (observations in, the perturbed observations rho_i =
o_i + d tanh(chi_i(o_i)) out; ``d`` a predict parameter, default the training budget). Both are pyfunc models
from code (``model_code.py``, no pickled object) around the run's ``policy.pt``; the file's sha256 is recorded in
the model, checked when the model loads and when a ``models:/`` source is fetched (into a local cache,
``$RMA3C_RAY_CACHE`` or ~/.cache/rma3c-ray, one directory per model version and store: ``cache_entry``)."""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from rma3c_ray import __version__
from rma3c_ray.algorithms import get_algorithm
from rma3c_ray.checkpoints import sha256_file
from rma3c_ray.errors import UserError, redact
from rma3c_ray.perturbation.chi_star import POLICY_FILE, load_policy
from rma3c_ray.runs.tracking import absolute_uri

log = logging.getLogger(__name__)

MODEL_CODE = Path(__file__).with_name("model_code.py")
MODELS = ("policy", "adversary")  # the logged models' names in a run
MODEL_TAG = "model/{}"  # run tag: the logged model's URI (models:/m-...)
CACHE_ENV = "RMA3C_RAY_CACHE"
MODELS_PREFIX = "models:/"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}")


def model_io(blob: dict, what: str, rows: int = 2) -> tuple[dict, dict]:
    """An input example (zeros, ``rows`` per agent) and the model's output on it, for the signature."""
    pol = get_algorithm(blob["meta"]["algo"]).inference_policy(blob)
    obs = [np.zeros((rows, k), np.float32) for k in pol.obs_dims]
    out = pol.action_probs(obs) if what == "policy" else pol.perturbed(obs)
    return dict(zip(pol.agents, obs)), dict(zip(pol.agents, out))


def log_models(ckpt: Path) -> dict:
    """Log the checkpoint's policy (and adversary) to the active MLflow run; returns {name: model URI}, also
    tagged on the run (``model/policy``, ``model/adversary``)."""
    import mlflow  # deferred: MLflow is slow to import
    from mlflow.models import infer_signature

    f = Path(ckpt) / POLICY_FILE
    blob = load_policy(str(f))
    meta = blob["meta"]
    has_adv = get_algorithm(meta["algo"]).inference_policy(blob).has_adversary
    sha = sha256_file(f)
    import torch  # deferred: torch is slow to import

    reqs = [f"rma3c-ray=={__version__}", f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}"]
    uris = {}
    with tempfile.TemporaryDirectory() as d:
        for what in MODELS if has_adv else MODELS[:1]:
            example, out = model_io(blob, what)
            params = {"d": float(meta["settings"]["d"])} if what == "adversary" else None
            # the model's own settings as an artifact: MLflow would copy a model_config into the run's params
            conf = Path(d) / f"{what}.json"
            conf.write_text(json.dumps({"output": what, "policy_sha256": sha}))
            info = mlflow.pyfunc.log_model(
                name=what, python_model=str(MODEL_CODE), artifacts={"policy": str(f), "config": str(conf)},
                signature=infer_signature(example, out, params), input_example=example, pip_requirements=reqs,
                metadata={"policy_sha256": sha, "algo": meta["algo"], "task": meta["task"], "agents": list(example)})
            uris[what] = info.model_uri
            mlflow.set_tag(MODEL_TAG.format(what), info.model_uri)
    return uris


def check_model_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise UserError(f"model name must be letters, digits, '_', '-' or '.' (not first), at most 128, got {name!r}")
    return name


def register(run_id: str, *, name: str, what: str = "policy", aliases: tuple = (), tracking_uri: str) -> dict:
    """Register the ``what`` model of MLflow run ``run_id`` as a new version of ``name``, with ``aliases``
    (each moves to this version). Returns name, version, model URI and aliases."""
    import mlflow  # deferred: MLflow is slow to import
    from mlflow.tracking import MlflowClient

    check_model_name(name)
    for a in aliases:
        check_model_name(a)
        if re.fullmatch(r"v\d+", a) or a == "latest":
            raise UserError(f"alias {a!r} is reserved by MLflow (latest, v<N>); choose another")
    client = MlflowClient(tracking_uri)
    try:
        run = client.get_run(run_id)
    except Exception as e:  # noqa: BLE001 - unknown id, unusable store
        raise UserError(f"no MLflow run {run_id!r} in {tracking_uri}: {str(e).strip().splitlines()[0][:160]}") from None
    uri = run.data.tags.get(MODEL_TAG.format(what))
    if not uri:
        has = [m for m in MODELS if MODEL_TAG.format(m) in run.data.tags]
        raise UserError(f"MLflow run {run_id} has no logged {what} model (it has: {', '.join(has) or 'none'}; "
                        f"models are logged when a training finishes)")
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_registry_uri(tracking_uri)
    mv = mlflow.register_model(uri, name)
    for a in aliases:
        client.set_registered_model_alias(name, a, mv.version)
    return {"name": name, "version": int(mv.version), "model_uri": uri, "aliases": list(aliases), "run_id": run_id}


def is_model_uri(text: str) -> bool:
    return isinstance(text, str) and text.startswith(MODELS_PREFIX)


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "rma3c-ray")


def _pinned(uri: str, client) -> tuple[str, str]:
    """(an immutable URI for ``uri``, what identifies its content in the store): an alias is resolved to its
    current version, and a version is named with the logged model it points at (a registered model deleted and
    made again reuses version 1 for other content)."""
    ref = uri[len(MODELS_PREFIX):]
    if "@" in ref:
        name, alias = ref.split("@", 1)
        try:
            mv = client.get_model_version_by_alias(name, alias)
        except Exception as e:  # noqa: BLE001 - no such model or alias
            raise UserError(f"{uri}: no registered model {name!r} with alias {alias!r} "
                            f"({str(e).strip().splitlines()[0][:120]})") from None
        ref = f"{name}/{mv.version}"
    name, sep, version = ref.rpartition("/")
    source = ref
    if sep and version.isdigit():
        try:
            mv = client.get_model_version(name, version)
            source = f"{ref} {mv.source} {mv.run_id}"
        except Exception as e:  # noqa: BLE001 - no such model or version
            raise UserError(f"{uri}: no registered model version {ref!r} ({str(e).strip().splitlines()[0][:120]})"
                            ) from None
    return MODELS_PREFIX + ref, source


def cache_entry(uri: str, tracking_uri: str, source: str) -> Path:
    """The cache directory of one model's content in one store: keyed by the store (its URI, absolute, without
    its password) and by what the store says the model is, so a same-named model of another store, or of the
    same store made again, is never taken for it. Entries are written once and never replaced."""
    store = redact(absolute_uri(tracking_uri))
    digest = hashlib.sha256(f"{store}\n{source}".encode()).hexdigest()[:20]
    readable = re.sub(r"[^A-Za-z0-9_.\-]", "_", uri[len(MODELS_PREFIX):])[:80]
    return cache_root() / "models" / f"{readable}-{digest}"


def fetch_policy(uri: str, tracking_uri: str) -> str:
    """The local ``policy.pt`` of a ``models:/`` URI: fetched once into its cache entry (``cache_entry``) under a
    file lock, so processes that fetch it at once download it once and none reads a half-made entry (written
    aside, renamed into place, never replaced), and checked against the sha256 its model records on every use."""

    import mlflow  # deferred: MLflow is slow to import
    from mlflow.models import Model
    from mlflow.tracking import MlflowClient

    pinned, source = _pinned(uri, MlflowClient(tracking_uri, registry_uri=tracking_uri))
    root = cache_entry(pinned, tracking_uri, source)
    if not (root / "MLmodel").is_file():
        root.parent.mkdir(parents=True, exist_ok=True)
        with open(root.parent / f"{root.name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also if this process dies
            if not (root / "MLmodel").is_file():  # another process may have fetched it while this one waited
                tmp = Path(tempfile.mkdtemp(prefix=root.name + ".", dir=root.parent))
                try:
                    # models:/ URIs resolve through the process's tracking and registry stores, not the argument's
                    mlflow.set_tracking_uri(tracking_uri)
                    mlflow.set_registry_uri(tracking_uri)
                    mlflow.artifacts.download_artifacts(artifact_uri=pinned, dst_path=str(tmp),
                                                        tracking_uri=tracking_uri)
                    if root.exists():  # an entry without its MLmodel: left by a fetch from before entries had locks
                        shutil.rmtree(root)
                    os.rename(tmp, root)
                    log.info("fetched %s into the cache entry %s", uri, root)
                except Exception as e:  # noqa: BLE001 - unknown model, unreachable store
                    shutil.rmtree(tmp, ignore_errors=True)
                    raise UserError(f"cannot fetch {uri}: {str(e).strip().splitlines()[0][:200]}") from None
    try:
        sha = (Model.load(str(root / "MLmodel")).metadata or {}).get("policy_sha256")
    except Exception:  # noqa: BLE001
        sha = None
    f = root / "artifacts" / POLICY_FILE
    if not sha or not f.is_file():
        raise UserError(f"{uri} is not a policy model of rma3c-ray (no {POLICY_FILE} with a recorded sha256)")
    if sha256_file(f) != sha:
        raise UserError(f"{uri}: its cached {f} does not match the sha256 its model records: refused "
                        f"(delete {root} to fetch it again)")
    return str(f)


def source_run_of(policy_file: str) -> str | None:
    """The MLflow run that logged the model a ``fetch_policy`` file came from (None: unknown)."""
    from mlflow.models import Model  # deferred: MLflow is slow to import

    try:
        return Model.load(str(Path(policy_file).parent.parent / "MLmodel")).run_id
    except Exception:  # noqa: BLE001
        return None
