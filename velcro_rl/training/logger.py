"""TorchRL loggers for training runs: construction, namespaced metrics, resume-safe steps.

Metric names are namespaced ``train/``, ``eval/`` and ``time/``; every scalar is logged against one
global step (collected decisions). On resume the run is rewound to the checkpoint's step so nothing
is logged twice: CSV rows after it are dropped, TensorBoard events after it are purged
(``SummaryWriter(purge_step=...)``), and W&B resumes the same run id (offline by default; upload
later with ``wandb sync <run_dir>/wandb/offline-run-*``).
"""

from __future__ import annotations

import json
import os
import struct
import time
import uuid
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

LOGGER_BACKENDS = ("wandb", "csv", "tensorboard", "none")
DECISIONS_AXIS = "time/decisions"
"""W&B's default x-axis: collected decisions (the CSV and TensorBoard step)."""
WANDB_STEP_METRICS = (DECISIONS_AXIS, "time/episodes", "time/train_minutes")
"""x-axes a W&B panel can switch between (each logged in every row)."""


def new_run_id() -> str:
    """A fresh 8-character run id (used as the W&B run id and kept in checkpoints)."""
    return uuid.uuid4().hex[:8]


def truncate_csv_scalars(csv_dir: str | os.PathLike, max_step: int) -> int:
    """Drop rows with ``step > max_step`` from every ``scalars/*.csv`` under ``csv_dir``.

    Returns the number of rows removed. Files are rewritten atomically.
    """
    from velcro_rl.utils.checkpoint import atomic_write_text

    removed = 0
    for path in Path(csv_dir).rglob("*.csv"):
        if "scalars" not in path.parts:
            continue
        kept, dropped = [], 0
        text = path.read_text()
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        elif lines:
            lines.pop()  # not newline-terminated: torn by a killed write
            dropped += 1
        for line in lines:
            if not line.strip():
                continue
            try:
                first, second = line.split(",", 1)
                step = int(float(first))
                float(second)
            except ValueError:
                dropped += 1  # a malformed (torn) line
                continue
            if step > max_step:
                dropped += 1
            else:
                kept.append(line)
        if dropped:
            atomic_write_text(path, "".join(f"{row}\n" for row in kept))
            removed += dropped
    return removed


def read_csv_scalars(csv_dir: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """Read a CSVLogger run back: ``{metric name: [(step, value), ...]}`` (torn lines skipped)."""
    out: dict[str, list[tuple[int, float]]] = {}
    for path in Path(csv_dir).rglob("*.csv"):
        parts = path.parts
        if "scalars" not in parts:
            continue
        rel = Path(*parts[parts.index("scalars") + 1 :]).with_suffix("")
        rows = []
        text = path.read_text()
        lines = text.split("\n")
        lines = lines[:-1]  # the last piece is "" or a line torn by a killed write
        for line in lines:
            try:
                step, value = line.split(",", 1)
                rows.append((int(float(step)), float(value)))
            except ValueError:
                continue  # malformed (torn) line
        out[rel.as_posix()] = rows
    return out


def read_events(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The run's ``events.jsonl`` (checkpoints, resumes, validations, collector workers) as dicts;
    a line torn by a kill is skipped."""
    path = Path(run_dir) / "events.jsonl"
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out


class EventLog:
    """Appends the run's milestones (checkpoints, resumes, validations, collector workers) to
    ``<run_dir>/events.jsonl``, one JSON object a line with ``event`` and ``time``; read back with
    :func:`read_events`."""

    def __init__(self, run_dir: str | os.PathLike):
        self.path = Path(run_dir) / "events.jsonl"

    def write(self, kind: str, **data: Any) -> None:
        """Append one event of type ``kind`` with ``data``."""
        with open(self.path, "a") as f:
            f.write(json.dumps({"event": kind, "time": time.time(), **data}) + "\n")


def default_exp_name(cfg) -> str:
    """``<agent>-<obs>-tau<tau>-<env>-s<seed>`` of a training config."""
    name = cfg.env.name if isinstance(cfg.env.name, str) else "geometry"
    return f"{cfg.agent.name}-{cfg.env.obs}-tau{cfg.env.tau}-{name}-s{cfg.seed}"


def run_tags(cfg) -> list[str]:
    """Dashboard tags of a run: ``agent:<name>``, ``obs:<ablation>``, ``tau:<k>``, ``env:<name>``."""
    env = cfg.env.name if isinstance(cfg.env.name, str) else "geometry"
    return [f"agent:{cfg.agent.name}", f"obs:{cfg.env.obs}", f"tau:{cfg.env.tau}", f"env:{env}"]


def sweep_name() -> str | None:
    """In a Hydra multirun, the sweep folder's name (the W&B group of its runs); else None."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
        if hc.mode == RunMode.MULTIRUN:
            return "_".join(Path(hc.sweep.dir).parts[-2:])
    except Exception:  # noqa: BLE001 - not under Hydra
        pass
    return None


_WANDB_BLOCK = 32768  # the .wandb file is a LevelDB-style log: 32 KiB blocks of (crc, length, type) records


def _wandb_records(path: Path):
    data = Path(path).read_bytes()
    if data[:4] != b":W&B":
        raise ValueError(f"{path} is not a W&B run file")
    pos, pending = 7, b""
    while pos + 7 <= len(data):
        left = _WANDB_BLOCK - pos % _WANDB_BLOCK
        if left < 7:  # block trailer
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and length == 0:  # zero padding up to the next block
            pos += left
            continue
        if pos + 7 + length > len(data):  # a record torn at the end (still being written, or killed)
            return
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 1:  # full record
            yield chunk
        elif kind == 2:  # first fragment
            pending = chunk
        elif kind == 3:  # middle
            pending += chunk
        elif kind == 4:  # last
            yield pending + chunk
            pending = b""


def _wandb_parsed_records(path: Path):
    """The run file's complete records as ``wandb_internal_pb2.Record`` messages, in order."""
    from wandb.proto import wandb_internal_pb2

    for raw in _wandb_records(path):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(raw)
        yield record


WANDB_CLOSE_TIMEOUT_S = 60.0
"""How long :meth:`MetricLogger.close` waits for W&B's service to write the run's end."""


def wait_for_wandb_file(path: str | os.PathLike, timeout_s: float = WANDB_CLOSE_TIMEOUT_S,
                        poll_s: float = 0.2) -> bool:
    """Wait until a W&B run file holds its ``exit`` record; True once it does, False on timeout.

    ``wandb.finish()`` (0.31, offline) can return before its service process has written the run
    to disk: measured here under load, the file held only its 7-byte header when ``finish``
    returned and every record a few seconds later. A job that exits at once (a cluster array task)
    would lose the run; a reader would see an empty history.
    """
    path = Path(path)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if path.is_file() and any(r.WhichOneof("record_type") == "exit" for r in _wandb_parsed_records(path)):
                return True
        except (OSError, ValueError):  # not yet created, or no header yet: look again
            pass
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def read_wandb_offline(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Read back what an offline W&B run logged, without syncing it.

    ``run_dir`` is a training run folder (its ``wandb/offline-run-*``, newest first) or one
    ``offline-run-*`` folder. Returns ``{"history": [row, ...], "summary": {key: value}, "metrics":
    {name or glob: step metric}, "tags": [...], "group": str, "job_type": str}`` where each history
    row is a dict of the values logged in one ``wandb.log`` call and the summary holds the last value
    of every key; ``metrics`` are the ``define_metric`` declarations; ``complete`` says whether the
    file holds the run's ``exit`` record (False: the run is still going, was killed, or its service
    has not finished writing: see :func:`wait_for_wandb_file`).
    """
    root = Path(run_dir)
    files = sorted(root.glob("run-*.wandb")) or sorted(root.glob("wandb/offline-run-*/run-*.wandb"))
    if not files:
        raise FileNotFoundError(f"no offline W&B run under {root}")
    history, summary, metrics = [], {}, {}
    run: dict[str, Any] = {"tags": [], "group": "", "job_type": ""}
    complete = False
    for record in _wandb_parsed_records(files[-1]):
        kind = record.WhichOneof("record_type")
        if kind == "history":
            history.append({(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in record.history.item})
        elif kind == "summary":
            for item in record.summary.update:
                summary[item.key or "/".join(item.nested_key)] = json.loads(item.value_json)
        elif kind == "metric":
            m = record.metric
            metrics[m.name or m.glob_name] = m.step_metric or None
        elif kind == "run":
            run = {"tags": list(record.run.tags), "group": record.run.run_group, "job_type": record.run.job_type}
        elif kind == "exit":
            complete = True
    return {"history": history, "summary": summary, "metrics": metrics, "complete": complete, **run}


class MetricLogger:
    """Thin wrapper over a TorchRL logger (or none) with namespaced, resume-safe scalar logging.

    Args:
        backend: ``"wandb"``, ``"csv"``, ``"tensorboard"`` or ``"none"``.
        run_dir: the run directory; logs go under ``<run_dir>/logs`` (W&B: ``<run_dir>/wandb``).
        exp_name: run name shown on dashboards.
        run_id: stable id of the run (W&B id); a new one is made when ``None``.
        resume_step: when resuming, the checkpoint's step: logs after it are removed/purged.
        project: W&B project.
        offline: W&B offline mode (default; no account or network needed).
        config: the resolved config, recorded as hyper-parameters.
        entity, group, tags, job_type: W&B run metadata (runs of one sweep share a group; the
            trainer tags each run with its agent, obs, tau and env).
    """

    def __init__(
        self,
        backend: str,
        run_dir: str | os.PathLike,
        exp_name: str,
        run_id: str | None = None,
        resume_step: int | None = None,
        project: str = "velcro-rl",
        offline: bool = True,
        config: Mapping[str, Any] | None = None,
        entity: str | None = None,
        group: str | None = None,
        tags: list[str] | None = None,
        job_type: str | None = None,
    ) -> None:
        if backend not in LOGGER_BACKENDS:
            raise ValueError(f"logger.backend must be one of {LOGGER_BACKENDS}, got {backend!r}")
        self.backend = backend
        self.run_dir = Path(run_dir)
        self.run_id = run_id or new_run_id()
        self.logger = None
        log_dir = self.run_dir / "logs"
        if backend == "csv":
            from torchrl.record.loggers import CSVLogger

            if resume_step is not None:
                truncate_csv_scalars(log_dir / exp_name, resume_step)
            self.logger = CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
        elif backend == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger

            self.logger = TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
            if resume_step is not None:
                from torch.utils.tensorboard import SummaryWriter

                self.logger.experiment.close()
                self.logger.experiment = SummaryWriter(
                    log_dir=str(log_dir / exp_name), purge_step=int(resume_step) + 1
                )
        elif backend == "wandb":
            from torchrl.record.loggers import WandbLogger

            if offline:
                os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            kwargs: dict[str, Any] = {}
            if entity:
                kwargs["entity"] = entity
            if group:
                kwargs["group"] = group
            if tags:
                kwargs["tags"] = list(tags)
            if job_type:
                kwargs["job_type"] = job_type
            self.logger = WandbLogger(
                exp_name=exp_name,
                offline=offline,
                save_dir=str(self.run_dir),
                id=self.run_id,
                project=project,
                log_env_packages=False,
                **kwargs,
            )
            self._define_wandb_metrics()
        if self.logger is not None and config is not None and resume_step is None:
            try:
                self.logger.log_hparams(dict(config))
            except Exception:  # noqa: BLE001 - hparams are a nicety, never fatal
                pass

    def log(self, metrics: Mapping[str, float], step: int, axes: Mapping[str, float] | None = None) -> None:
        """Log scalars (names already namespaced, e.g. ``train/loss``) at ``step`` (decisions).

        ``axes``: the dashboard's other x-axes at this step (``time/episodes``,
        ``time/train_minutes``). W&B gets one row per call holding the metrics, ``time/decisions``
        and the axes, every metric plotted against ``time/decisions`` by default (see
        :data:`WANDB_STEP_METRICS`); CSV and TensorBoard log each scalar at ``step``.
        """
        if self.logger is None or not metrics:
            return
        values = {name: float(value) for name, value in metrics.items() if value is not None}
        if self.backend == "wandb":
            row = {**values, **{k: float(v) for k, v in (axes or {}).items()}, DECISIONS_AXIS: float(step)}
            self.logger.experiment.log(row)
            return
        for name, value in values.items():
            self.logger.log_scalar(name, value, step=int(step))

    def log_video_file(self, name: str, path: str | os.PathLike, step: int, fps: int = 8) -> bool:
        """Log an MP4 file (W&B: a ``wandb.Video`` in a row with ``time/decisions`` = ``step``).
        Returns False for backends that do not show videos (the file stays where it is)."""
        if self.logger is None or self.backend != "wandb":
            return False
        import wandb

        self.logger.experiment.log({name: wandb.Video(str(path), fps=fps, format="mp4"), DECISIONS_AXIS: float(step)})
        return True

    def summarize_best(self, names: list[str]) -> None:
        """W&B: keep the best (max) value of ``names`` in the run summary beside the last one (e.g.
        the validation success ``eval/case2/eta``, to sort runs by it). No-op for other backends."""
        if self.logger is None or self.backend != "wandb":
            return
        for name in names:
            self.logger.experiment.define_metric(name, step_metric=DECISIONS_AXIS, summary="max,last")

    def _define_wandb_metrics(self) -> None:
        """Step axes for the dashboard: every metric against decisions by default, with episodes and
        training minutes available as x-axes."""
        run = self.logger.experiment
        for axis in WANDB_STEP_METRICS:
            run.define_metric(axis, hidden=False)
        for prefix in ("train", "eval", "time"):
            run.define_metric(f"{prefix}/*", step_metric=DECISIONS_AXIS)

    def close(self) -> None:
        """Flush and close the backend (``wandb.finish`` for W&B)."""
        if self.logger is None:
            return
        exp = self.logger.experiment
        if self.backend == "wandb":
            sync_file = getattr(getattr(exp, "settings", None), "sync_file", None)
            exp.finish()
            if sync_file and not wait_for_wandb_file(sync_file):
                warnings.warn(
                    f"W&B's service had not written the run's end to {sync_file} "
                    f"{WANDB_CLOSE_TIMEOUT_S:.0f} s after finish(); "
                    "the offline run may be incomplete",
                    RuntimeWarning,
                    stacklevel=2,
                )
        elif self.backend == "tensorboard":
            exp.close()
        elif self.backend == "csv":
            for fd in getattr(exp, "files", {}).values():
                try:
                    fd.close()
                except Exception:  # noqa: BLE001
                    pass
            exp.files = {}
        self.logger = None
