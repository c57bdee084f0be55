"""The Hydra tree composes for every combination, and bad configs fail at start naming the key."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf

import velcro_rl.training.config  # noqa: F401 - registers the schemas
from velcro_rl.envs.torchrl_env import EnvConfig
from velcro_rl.modules.config import QNetConfig
from velcro_rl.training.config import TrainConfig, validate_train_config
from velcro_rl.utils.structured import to_dataclass

CONF = str(Path(__file__).resolve().parents[1] / "conf")
AGENTS = ("multistep", "singlestep", "reactive")
TAUS = (1, 2, 4, 8)
OBS = ("full", "no_force", "no_position")
ENVS = ("case1", "case2", "case3", "train")
LOGGERS = ("wandb", "csv", "tensorboard", "none")


@pytest.fixture(scope="module")
def hydra_conf():
    with initialize_config_dir(config_dir=CONF, version_base=None):
        yield


def _compose(*overrides, name="train"):
    return compose(name, overrides=list(overrides))


def test_group_options_on_disk():
    root = Path(CONF)
    assert {p.stem for p in (root / "env").glob("*.yaml")} == set(ENVS)
    assert set(AGENTS) <= {p.stem for p in (root / "agent").glob("*.yaml")}
    assert {p.stem for p in (root / "obs").glob("*.yaml")} == set(OBS)
    assert {p.stem for p in (root / "logger").glob("*.yaml")} == set(LOGGERS)
    assert {"smoke", "paper"} <= {p.stem for p in (root / "experiment").glob("*.yaml")}


def test_every_combination_composes(hydra_conf):
    n = 0
    for agent, tau, obs, env in itertools.product(AGENTS, TAUS, OBS, ENVS):
        cfg = _compose(f"agent={agent}", f"tau={tau}", f"obs={obs}", f"env={env}")
        validate_train_config(cfg)
        assert cfg.agent.name == agent and cfg.env.name == env and cfg.env.obs == obs
        assert cfg.env.tau == (tau if agent == "multistep" else 1)
        assert cfg.agent.qnet.recurrent == (agent != "reactive")
        assert cfg.agent.qnet.use_tactile == (obs != "no_force")
        assert cfg.agent.qnet.use_position == (obs != "no_position")
        # the resolved config instantiates the component dataclasses (their __post_init__ checks run)
        to_dataclass(EnvConfig, cfg.env)
        to_dataclass(QNetConfig, cfg.agent.qnet)
        n += 1
    assert n == 3 * 4 * 3 * 4


def test_defaults(hydra_conf):
    cfg = _compose()
    assert cfg.agent.name == "multistep" and cfg.env.tau == 8 and cfg.env.obs == "full"
    assert cfg.env.name == "train"  # the paper's protocol
    assert cfg.train.updates_per_batch == 18  # docs/results/learning_efficiency.md
    assert cfg.optim.name == "rmsprop"
    assert cfg.logger.backend == "wandb" and cfg.logger.offline is True
    assert cfg.train.max_minutes == 60.0
    # the default experiment's learner (docs/results/learning.md)
    assert (cfg.agent.qnet.tactile_lstm_hidden, cfg.agent.qnet.tactile_hidden) == (64, 128)
    assert cfg.optim.lr == pytest.approx(1e-4) and cfg.loss.n_step == 4 and cfg.loss.hard_period == 100
    # the composed config is the typed schema
    assert OmegaConf.get_type(cfg) is TrainConfig


def test_the_run_seed_seeds_the_environment(hydra_conf):
    """`seed=<n>` draws the training env's geometries from seed n (it used to leave env.seed at 0,
    so runs of different seeds trained on one geometry stream); env.seed still overrides it."""
    from velcro_rl.train import Trainer

    assert _compose("seed=3").env.seed == 3
    assert _compose("seed=3", "env.seed=5").env.seed == 5
    trainer = Trainer(_compose("seed=2", "logger=none"), run_dir=None)  # its component configs, nothing built
    assert trainer.env_cfg.seed == 2


@pytest.mark.parametrize("logger", LOGGERS)
def test_loggers(hydra_conf, logger):
    assert _compose(f"logger={logger}").logger.backend == logger


@pytest.mark.parametrize("experiment", ["smoke", "paper"])
def test_experiments_compose(hydra_conf, experiment):
    cfg = _compose(f"experiment={experiment}")
    validate_train_config(cfg)
    if experiment == "paper":
        assert cfg.env.name == "train" and cfg.optim.lr == pytest.approx(2e-5)
        assert cfg.train.total_episodes == 1500 and cfg.agent.qnet.norm == "batch"
        # the authors' encoder and one-step targets, not the default experiment's
        assert (cfg.agent.qnet.tactile_lstm_hidden, cfg.agent.qnet.tactile_hidden) == (234, 512)
        assert cfg.loss.n_step == 1 and cfg.loss.hard_period == 1000
        # a command-line group choice still wins over the preset's
        assert _compose("experiment=paper", "env=case1").env.name == "case1"
    else:
        assert cfg.train.total_frames <= 1000 and cfg.eval.episodes >= 1


def test_evaluate_config(hydra_conf):
    cfg = _compose("agent=open_loop", "case=2", "episodes=10", name="evaluate")
    assert cfg.agent.name == "open_loop" and cfg.case == 2 and cfg.episodes == 10
    cfg = _compose("checkpoint=/some/run", name="evaluate")
    assert cfg.agent is None and cfg.checkpoint == "/some/run"
    with pytest.raises(ConfigCompositionException, match="case"):
        _compose("case=one", name="evaluate")


@pytest.mark.parametrize(
    "override, needle",
    [
        ("optim.lrr=1e-3", "optim.lrr"),  # misspelt key
        ("train.total_frames=lots", "train.total_frames"),  # wrong type
        ("env.tau=two", "env.tau"),
        ("agent.qnet.recurrent=maybe", "agent.qnet.recurrent"),
        ("seeed=1", "seeed"),
        ("tau=big", "tau"),
    ],
)
def test_bad_override_names_the_key(hydra_conf, override, needle):
    with pytest.raises(ConfigCompositionException) as info:
        _compose(override)
    text = str(info.value) + "".join(str(e) for e in _causes(info.value))
    assert needle in text


def test_unknown_group_option(hydra_conf):
    with pytest.raises(MissingConfigException, match="agent/foo"):
        _compose("agent=foo")


@pytest.mark.parametrize(
    "overrides, needle",
    [
        (["agent=open_loop"], "scripted baseline"),
        (["agent=singlestep", "env.tau=4"], "env.tau=1"),
        (["obs=no_force", "agent.qnet.use_tactile=true"], "env.obs=no_force"),
        (["optim.name=lbfgs"], "optim.name"),
        (["logger.backend=mlflow"], "logger.backend"),
        (["train.total_frames=null", "train.max_minutes=null"], "budget"),
    ],
)
def test_semantic_validation(hydra_conf, overrides, needle):
    cfg = _compose(*overrides)
    with pytest.raises(ValueError, match=needle):
        validate_train_config(cfg)


def test_component_validation_runs(hydra_conf):
    # Component dataclasses validate their values when the app instantiates them.
    cfg = _compose("env.stop_rule=sideways")
    with pytest.raises(ValueError, match="stop_rule"):
        to_dataclass(EnvConfig, cfg.env)


def _causes(err):
    seen = err.__cause__ or err.__context__
    while seen is not None:
        yield seen
        seen = seen.__cause__ or seen.__context__
