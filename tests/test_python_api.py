"""The RLlib-native Python API (issue #15, point 4): the configs exported, ``.environment()`` choosing the task,
``.training()`` taking the declared settings, RLlib's result keys, and Tune with a stopper on the episode return.
A real local Ray cluster (module fixture)."""

from __future__ import annotations

import pytest

from rma3c_ray.errors import UserError

pytestmark = [pytest.mark.usefixtures("ray_local"), pytest.mark.integration]
TINY = dict(warmup_steps=256, buffer_size=5000, train_batch_size_per_learner=64, steps_per_iteration=200,
            hidden=[16, 16], num_envs_per_env_runner=2)


def test_the_configs_are_exported_and_name_their_algorithms():
    import rma3c_ray.algorithms as algos

    for name, algo in (("MADDPGConfig", "maddpg"), ("M3DDPGConfig", "m3ddpg"), ("RMA3CConfig", "rma3c"),
                       ("MAPPOConfig", "mappo")):
        cls = getattr(algos, name)
        assert cls is algos.ALGORITHMS[algo].config_class() and cls().algo_name == algo
        assert cls().algo_class is algos.ALGORITHMS[algo].algo_class()


def test_environment_selects_the_task_and_training_takes_the_declared_settings():
    from rma3c_ray.algorithms import RMA3CConfig

    cfg = RMA3CConfig().environment("cn4").training(gda_steps=2, clean_anchor=0.25, gamma=0.9, **TINY)
    assert (cfg.task, cfg.gda_steps, cfg.clean_anchor, cfg.gamma, cfg.hidden) == ("cn4", 2, 0.25, 0.9, (16, 16))
    algo = cfg.build_algo()
    try:
        assert algo.task_info["agents"] == ["agent_0", "agent_1", "agent_2", "agent_3"]  # cn4 trains, not cn
        for _ in range(2):
            result = algo.train()
        runners = result["env_runners"]
        assert runners["num_episodes"] == 8 and runners["num_env_steps_sampled_lifetime"] == 400
        assert runners["episode_return_mean"] == result["family"]["episode_return_mean"] < 0
    finally:
        algo.stop()
    cfg = RMA3CConfig().environment(env_config={"task": "pd", "episode_len": 10})
    assert (cfg.task, cfg.episode_len) == ("pd", 10)


@pytest.mark.parametrize("call, needle", [
    (lambda c: c.environment("CartPole-v1"), "environment(env=...) takes one of cn, cn4, cn6, et, ka, pd"),
    (lambda c: c.environment(env_config={"task": "zz"}), "env_config task must be one of"),
    (lambda c: c.training(actor_lrr=0.1), "unknown rma3c setting 'actor_lrr'; did you mean actor_lr?"),
    # RLlib's generic lr would be taken and never read (actor_lr, critic_lr, adversary_lr govern): as --set lr=
    (lambda c: c.training(lr=1e-3), "unknown rma3c setting 'lr'; did you mean actor_lr, critic_lr, adversary_lr"),
    (lambda c: c.training(clean_anchor=2.0).validate(), "clean_anchor must be a number in [0, 1]"),
])
def test_bad_builder_calls_are_one_line_errors(call, needle):
    from rma3c_ray.algorithms import RMA3CConfig

    with pytest.raises(UserError) as e:
        call(RMA3CConfig())
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_tune_stops_a_trial_on_its_episode_return(tmp_path):
    """Tune runs the Algorithm class as its trainable (it used to recurse forever exporting it: the algorithm and
    its config named each other as class attributes) and its stopper reads env_runners/episode_return_mean."""
    from ray import tune

    from rma3c_ray.algorithms import MADDPGConfig

    cfg = MADDPGConfig().environment("cn").training(**TINY)
    # the return threshold is reached by the first iteration's episodes: Tune stops there, not at iteration 5
    stop = {"env_runners/episode_return_mean": -1e9, "training_iteration": 5}
    result = tune.Tuner(cfg.algo_class, param_space=cfg,
                        run_config=tune.RunConfig(stop=stop, storage_path=str(tmp_path), verbose=0)).fit()[0]
    assert result.error is None and result.metrics["env_runners"]["episode_return_mean"] < 0
    assert result.metrics["training_iteration"] == 1
