"""Trained policies as MLflow models (``runs.models``): logged by every training, loaded with MLflow's own
``mlflow.pyfunc.load_model``, registered with aliases, and used as ``models:/`` policy and chi* sources."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import cli_in_process, tiny_config
from rma3c_ray.algorithms import ALGORITHMS

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "rma3c_ray.cli"]
TINY_SETS = ["--set", "warmup_steps=256", "--set", "buffer_size=5000", "--set", "train_batch_size_per_learner=64",
             "--set", "steps_per_iteration=200", "--set", "train_every=50", "--set", "gda_steps=2",
             "--set", "hidden=[16, 16]"]


@pytest.mark.usefixtures("ray_local")  # building an algorithm starts Ray (RLlib's ray.put) even without runners
@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_the_inference_policy_acts_as_the_algorithms_own_module(algo, tmp_path):
    """Every algorithm's exported policy as the pure-torch function the MLflow model runs gives the action
    probabilities of the algorithm's own RL module (and RMA3C's adversaries its perturbation), on random
    observations of the untrained networks."""
    from rma3c_ray.perturbation.chi_star import load_policy

    spec = ALGORITHMS[algo]
    cfg = tiny_config(algo, num_env_runners=0)
    algo_obj = cfg.build_algo()
    try:
        ckpt = algo_obj.save_to_path(str(tmp_path / "ckpt"))
        blob = load_policy(ckpt)
        pol = spec.inference_policy(blob)
        info = cfg.task_info()
        assert pol.agents == info["agents"] and pol.obs_dims == info["obs_dims"]
        g = torch.Generator().manual_seed(0)
        obs = [torch.randn(5, k, generator=g).numpy() for k in pol.obs_dims]
        got = pol.action_probs(obs)
        module = algo_obj.learner_group._learner.module[algo_obj.POLICY_MODULE_ID]
        with torch.no_grad():
            if spec.on_policy:  # MAPPO: the shared actor's categorical distribution
                want = [torch.softmax(module.pi(torch.as_tensor(o)), -1).numpy() for o in obs]
            else:
                x = module.nets.pad([torch.as_tensor(o) for o in obs])
                probs, seen = module.act(x, d=cfg.d, use_own_adversary=spec.has_adversary, explore=False)
                if spec.has_adversary:  # act() saw rho: compare the actors on the perturbed observations
                    rho = [seen[i, :, :k].numpy() for i, k in enumerate(pol.obs_dims)]
                    np.testing.assert_allclose(np.concatenate(pol.perturbed(obs)), np.concatenate(rho), atol=1e-6)
                    got = pol.action_probs(rho)
                want = [probs[i].numpy() for i in range(len(obs))]
        for g_, w_ in zip(got, want):
            np.testing.assert_allclose(g_, w_, atol=1e-6)
            np.testing.assert_allclose(g_.sum(-1), 1.0, atol=1e-5)
        assert pol.has_adversary == spec.has_adversary
    finally:
        algo_obj.stop()


def test_logged_models_load_register_and_serve_as_sources(tmp_path, monkeypatch, ray_per_test):
    """A finished RMA3C training logs its policy and adversary models; ``mlflow.pyfunc.load_model`` reproduces
    the checkpoint's actions and perturbations; ``register`` adds versions and aliases; a MADDPG baseline trains
    against chi* given as ``models:/name@alias`` and ``evaluate --model`` tests a registered policy."""
    import mlflow
    from mlflow.tracking import MlflowClient

    from rma3c_ray.algorithms import get_algorithm
    from rma3c_ray.perturbation.chi_star import load_policy

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("RMA3C_RAY_CACHE", str(tmp_path / "cache"))  # the fetched models' cache, for every command

    def run(args, cwd):  # in this process, on one Ray cluster (conftest.cli_in_process)
        return cli_in_process(args, cwd)

    r = run(["train", "--algo", "rma3c", "--env", "cn", "--episodes", "16", "--num-cpus", "2", "--tracking-uri", uri,
             "--json", *TINY_SETS], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Downloading artifacts" not in r.stderr and "Failed to log model config" not in r.stderr, r.stderr[-2000:]
    res = json.loads(r.stdout)
    client = MlflowClient(uri)
    tags = client.get_run(res["run_id"]).data.tags
    params = client.get_run(res["run_id"]).data.params
    assert "output" not in params and "policy_sha256" not in params  # the models add nothing to the run's params
    blob = load_policy(res["checkpoint"])
    pol = get_algorithm("rma3c").inference_policy(blob)
    obs = {a: np.random.default_rng(i).normal(size=(4, k)).astype(np.float32)
           for i, (a, k) in enumerate(zip(pol.agents, pol.obs_dims))}

    mlflow.set_tracking_uri(uri)
    policy = mlflow.pyfunc.load_model(tags["model/policy"])
    assert set(policy.metadata.signature.inputs.input_names()) == set(pol.agents)
    out = policy.predict(obs)
    want = pol.action_probs(list(obs.values()))
    for a, w in zip(pol.agents, want):
        np.testing.assert_allclose(out[a], w, atol=1e-6)
    # the checkpoint's own actors (the exported state, read independently of the inference function)
    sd = blob["state_dict"]
    h = np.concatenate([obs[pol.agents[0]], np.zeros((4, max(pol.obs_dims) - pol.obs_dims[0]), np.float32)], 1)
    for k in range(3):
        h = h @ sd[f"nets.actors.weights.{k}"][0].numpy() + sd[f"nets.actors.biases.{k}"][0].numpy()
        h = np.maximum(h, 0) if k < 2 else h
    p0 = np.exp(h - h.max(-1, keepdims=True))
    np.testing.assert_allclose(out[pol.agents[0]], p0 / p0.sum(-1, keepdims=True), atol=1e-5)
    adversary = mlflow.pyfunc.load_model(tags["model/adversary"])
    rho = adversary.predict(obs, params={"d": 0.25})
    for a, w in zip(pol.agents, pol.perturbed(list(obs.values()), 0.25)):
        np.testing.assert_allclose(rho[a], w, atol=1e-6)
        assert np.abs(rho[a] - obs[a]).max() <= 0.25 + 1e-6  # inside the admissible ball (paper Def. 3.1)

    reg = run(["register", "--run-id", res["run_id"], "--name", "chi-cn", "--model", "adversary",
               "--alias", "s0", "--tracking-uri", uri, "--json"], tmp_path)
    assert reg.returncode == 0, reg.stderr[-1500:]
    assert json.loads(reg.stdout)["version"] == 1
    assert str(client.get_model_version_by_alias("chi-cn", "s0").version) == "1"
    reg2 = run(["register", "--run-id", res["run_id"], "--name", "pol-cn", "--alias", "best", "--tracking-uri", uri],
               tmp_path)
    assert reg2.returncode == 0 and "models:/pol-cn@best" in reg2.stderr, reg2.stderr[-1500:]

    base = run(["train", "--algo", "maddpg", "--env", "cn", "--episodes", "8", "--num-cpus", "2", "--tracking-uri",
                uri, "--perturb", "adversary:models:/chi-cn@s0", "--json", *TINY_SETS[:10]], tmp_path)
    assert base.returncode == 0, base.stderr[-2000:]
    # a budget that ends inside the replay warm-up: said, and allowed (what is checked here needs no update)
    assert ("rma3c-ray: warning: maddpg trains nothing in 8 episodes: its first update comes after the replay "
            "warm-up of 256 transitions (11 episodes of 25 steps)") in base.stderr
    bmeta = json.loads((tmp_path / "runs/maddpg-cn-s0-adversary/run.json").read_text())
    copied = torch.load(tmp_path / "runs/maddpg-cn-s0-adversary/chi_star/policy.pt", weights_only=True)
    for k, v in sd.items():  # it trained against exactly the registered run's adversaries
        if k.startswith("nets.adversaries."):
            assert torch.equal(copied["state_dict"][k], v)
    # lineage names the model as given, which any machine can fetch, not this one's cache path (issue #33)
    assert bmeta["perturb_source"] == "models:/chi-cn@s0"
    assert client.get_run(json.loads(base.stdout)["run_id"]).data.tags["chi_star_source"] == "models:/chi-cn@s0"

    ev = run(["evaluate", "--model", "models:/pol-cn@best", "--episodes", "4", "--runs", "1", "--perturb",
              "adversary:models:/chi-cn/1", "--tracking-uri", uri, "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-2000:]
    assert json.loads(ev.stdout)["runs"] == 1
    assert "test/adversary/mean" in client.get_run(res["run_id"]).data.metrics  # logged to the model's run
    assert client.get_run(res["run_id"]).data.tags["test/adversary/protocol"] == "1x4 source=models:/chi-cn/1"

    # bad input, one line each (exit 2): a run without adversaries, an unknown alias, a reserved
    # alias, and a tampered cache (refused, not loaded)
    [cached] = (tmp_path / "cache/models").glob("chi-cn_1-*/artifacts/policy.pt")  # one entry: store + version
    cached.write_bytes(cached.read_bytes() + b"x")
    cmds = [
        [
            *CLI,
            "register",
            "--run-id",
            json.loads(base.stdout)["run_id"],
            "--name",
            "x",
            "--model",
            "adversary",
            "--tracking-uri",
            uri,
        ],
        [*CLI, "evaluate", "--model", "models:/chi-cn@nope", "--episodes", "4", "--tracking-uri", uri],
        [*CLI, "register", "--run-id", res["run_id"], "--name", "chi-cn", "--alias", "latest", "--tracking-uri", uri],
        [
            *CLI,
            "evaluate",
            "--checkpoint",
            res["checkpoint"],
            "--episodes",
            "4",
            "--perturb",
            "adversary:models:/chi-cn@s0",
            "--tracking-uri",
            uri,
        ],
    ]
    needles = ["has no logged adversary model", "no registered model 'chi-cn' with alias 'nope'", "reserved",
               "does not match the sha256"]
    for cmd, needle in zip(cmds, needles):
        p = run(cmd[len(CLI):], tmp_path)
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr, p.stderr[-1500:]
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr

    # a run trained on another node without a shared filesystem: its checkpoint_path is not here, so --run-id
    # and adversary:<run id> go through the model it logged (before: "no exported policy at '.../scratch/...'")
    Path(res["checkpoint"]).parent.parent.rename(tmp_path / "elsewhere")
    ev = run(["evaluate", "--run-id", res["run_id"], "--episodes", "4", "--runs", "1", "--tracking-uri", uri,
              "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-2000:]
    assert json.loads(ev.stdout)["checkpoint"].startswith(str(tmp_path / "cache"))
    assert "test/none/mean" in client.get_run(res["run_id"]).data.metrics
    ev = run(["evaluate", "--model", "models:/pol-cn@best", "--episodes", "4", "--runs", "1", "--perturb",
              f"adversary:{res['run_id']}", "--tracking-uri", uri, "--json"], tmp_path)
    assert ev.returncode == 0, ev.stderr[-2000:]
    # the run holds the models:/chi-cn/1 result: this one (the run id named as given) is not logged over it
    assert f"(1x4 source=models:/chi-cn/1; this one: 1x4 source={res['run_id']})" in ev.stderr, ev.stderr


def _store_with_model(tmp_path: Path, store: str, scale: float, uri: str | None = None) -> str:
    """A store (``uri``; default sqlite at ``tmp_path/store.db``) whose registered model ``secpol`` version 1 is the
    committed clean
    MADDPG policy with its actors' first weights times ``scale`` (other stores: other content, same name)."""
    import mlflow

    from rma3c_ray.runs.models import log_models, register

    blob = torch.load(REPO / "docs/results/attacks/maddpg-cn-s0-3000.policy.pt", weights_only=True)
    blob["state_dict"]["nets.actors.weights.0"] = blob["state_dict"]["nets.actors.weights.0"] * scale
    ckpt = tmp_path / f"{store}_ckpt"
    ckpt.mkdir()
    torch.save(blob, ckpt / "policy.pt")
    uri = uri or f"sqlite:///{tmp_path / f'{store}.db'}"
    mlflow.set_tracking_uri(uri)
    with mlflow.start_run() as run:
        log_models(ckpt)
    register(run.info.run_id, name="secpol", tracking_uri=uri)
    return uri


def test_the_model_cache_is_per_store_and_safe_across_processes(tmp_path, monkeypatch, pg_database):
    """models:/secpol/1 of two stores (sqlite and a real PostgreSQL) are two models: each store's fetch gets its
    own bytes (before: the second store silently got the first's cached copy). Three processes fetching one
    model into an empty cache at once all get it, and one of them downloads it, every round (before: the cache
    deleted the entry and swapped in a new one with no lock, and a reader between the two failed with
    FileNotFoundError)."""
    from rma3c_ray.checkpoints import sha256_file
    from rma3c_ray.runs.models import fetch_policy

    monkeypatch.setenv("RMA3C_RAY_CACHE", str(tmp_path / "cache"))
    a, b = _store_with_model(tmp_path, "a", 1.0), _store_with_model(tmp_path, "b", 2.0, uri=pg_database)
    fa, fb = fetch_policy("models:/secpol/1", a), fetch_policy("models:/secpol/1", b)
    assert fa != fb and sha256_file(fa) != sha256_file(fb)
    assert torch.load(fb, weights_only=True)["state_dict"]["nets.actors.weights.0"].abs().sum() > \
        torch.load(fa, weights_only=True)["state_dict"]["nets.actors.weights.0"].abs().sum()
    assert fetch_policy("models:/secpol/1", a) == fa  # a hit: the same entry
    code = ("import logging, sys; logging.basicConfig(level=logging.WARNING); "
            "logging.getLogger('rma3c_ray.runs.models').setLevel(logging.INFO); "
            "from rma3c_ray.runs.models import fetch_policy; print(fetch_policy('models:/secpol/1', sys.argv[1]))")
    for rnd in range(3):
        env = {**__import__("os").environ, "RMA3C_RAY_CACHE": str(tmp_path / f"cache{rnd}")}
        procs = [subprocess.Popen([sys.executable, "-c", code, a], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for _ in range(3)]
        outs = [(p.communicate(timeout=180), p.returncode) for p in procs]
        assert all(rc == 0 for _, rc in outs), [e[-800:] for (_, e), _ in outs]
        paths = {o.strip().splitlines()[-1] for (o, _), _ in outs}
        assert len(paths) == 1 and sha256_file(paths.pop()) == sha256_file(fa)
        assert sum(e.count("fetched models:/secpol/1 into the cache entry") for (_, e), _ in outs) == 1, rnd
