"""The paper's protocol as one cached, resumable command (what `scripts/pipeline.py` runs).

Robertshaw et al. 2025, "Training and evaluation":
  1. train five single-task SAC agents, one per task A1 ... A3R;
  2. evaluate each for 250 episodes, recording the trajectories (`algos.collection`);
  3. pre-fill the replay buffers of a multi-task SAC and a multi-task TD-MPC2 with them;
  4. train both for 1e7 exploration steps, evaluating every 2.5e5 steps for 250 episodes;
  5. compare them: the table with paired t-tests (`algos.study.report`) and the learning curves.

Every unit of work (one training run, one dataset, one report) is a stage with its own directory
and done marker (`algos.study.cache`), so re-running skips what is finished, and a crash costs
only the unfinished stage: a training stage resumes from its checkpoints/latest.pt (resume=true),
a dataset or report is rewritten from scratch. Stage configs are composed from the same Hydra
config and experiment as the pipeline, plus the pipeline's per-stage settings (the `pipeline:`
section of the experiment, `PipelineSettings`). Layout under the run directory:

    single_task/<task>/        stage 1 training runs (checkpoints/, metrics.csv)
    datasets/<task>/           stage 2 trajectory datasets (dataset/) and their episode records
    multi_task/<algo>/         stages 3-4 training runs, replay pre-filled from datasets/
    report/                    stage 5: table.*, per_patient.*, p_values.csv, plots, learning_curves.*
    report/single_task/        stage 2's table of the single-task agents (the paper's Table 1)
    report/held_out/           with held-out patients: the final agents on those patients
    pipeline.json              the settings and every stage's status and duration
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

from algos.baselines import BASELINES
from algos.checkpoint import load_checkpoint
from algos.collection import DEMONSTRATORS, collect_dataset
from algos.registry import available_algorithms
from algos.study.cache import completed, mark_done
from algos.study.curves import write_learning_curves
from algos.study.records import read_records, write_records
from algos.study.report import run_evaluation, write_report
from algos.training import compose_config, train
from envs.anatomy.patients import list_patients, patient_path
from envs.io_utils import atomic_write_text
from envs.tasks import TASK_NAMES, resolve_tasks, task_name, task_spec
from kernels.checks import is_int, is_number, require_valid

#: Keys the pipeline sets per stage; giving them on the command line is an error.
RESERVED_OVERRIDES = ("algo", "task", "run_dir", "resume", "replay.seed_from")
CHECKPOINT_CHOICES = ("best", "latest")
#: Config keys that do not change what a training stage produces (left out of its fingerprint).
NOT_FINGERPRINTED = ("run_dir", "resume", "logger", "pipeline")


# ------------------------------------------------------------------------------------------ settings
def _check(section: str, rules: dict[str, tuple[bool, str]], values: Any) -> None:
    require_valid(f"pipeline.{section}.", [(name, ok, valid) for name, (ok, valid) in rules.items()], values)


def _int_at_least(value: Any, low: int) -> bool:
    return is_int(value, low)


def _time_limit_ok(value: Any) -> bool:
    return value is None or (is_number(value) and value > 0)


def _budget_rules(stage) -> dict[str, tuple[bool, str]]:
    """Checks shared by the training stages: their step and wall-clock budgets."""
    return {
        "total_steps": (_int_at_least(stage.total_steps, 1), "an int >= 1"),
        "time_limit_s": (_time_limit_ok(stage.time_limit_s), "null or a number > 0"),
    }


@dataclass(frozen=True)
class SingleTaskStage:
    """Stage 1: one agent per task."""

    algo: str = "sac"
    total_steps: int = 10_000_000
    time_limit_s: float | None = None
    overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", tuple(self.overrides))
        algo_rule = {"algo": (self.algo in available_algorithms(), f"one of {available_algorithms()}")}
        _check("single_task", {**algo_rule, **_budget_rules(self)}, self)


@dataclass(frozen=True)
class _EpisodeStage:
    """A stage that runs a checkpoint's agent for some episodes (`section`: its key in `pipeline:`)."""

    section: ClassVar[str]
    episodes: int = 250
    num_envs: int = 16
    seed: int = 0
    checkpoint: str = "best"

    def _rules(self) -> dict[str, tuple[bool, str]]:
        return {
            "episodes": (_int_at_least(self.episodes, 1), "an int >= 1"),
            "num_envs": (_int_at_least(self.num_envs, 1), "an int >= 1"),
            "seed": (_int_at_least(self.seed, 0), "an int >= 0"),
            "checkpoint": (self.checkpoint in CHECKPOINT_CHOICES, f"one of {CHECKPOINT_CHOICES}"),
        }

    def __post_init__(self) -> None:
        _check(self.section, self._rules(), self)


@dataclass(frozen=True)
class CollectStage(_EpisodeStage):
    """Stage 2: record each single-task agent's episodes (or a demonstrator's, on its task)."""

    section: ClassVar[str] = "collect"
    seed: int = 2024
    #: Who records them: "agent" (the paper's), or the privileged "oracle" / "scripted" controller.
    demonstrator: str = "agent"

    def _rules(self) -> dict[str, tuple[bool, str]]:
        valid = (self.demonstrator in DEMONSTRATORS, f"one of {DEMONSTRATORS}")
        return {**super()._rules(), "demonstrator": valid}


@dataclass(frozen=True)
class MultiTaskStage:
    """Stages 3-4: multi-task agents with pre-filled replay.

    `store_recurrent_state` is false by default: the recorded trajectories carry the single-task
    agents' LSTM states, which mean nothing to the new networks, so every sampled sequence starts
    from a zero state and its burn-in (R2D2's zero-state strategy, Kapturowski et al. 2019).
    """

    algos: tuple[str, ...] = ("sac", "tdmpc2")
    total_steps: int = 10_000_000
    time_limit_s: float | None = None
    store_recurrent_state: bool = False
    overrides: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "algos", tuple(self.algos))
        object.__setattr__(self, "overrides", {k: tuple(v or ()) for k, v in dict(self.overrides or {}).items()})
        valid = available_algorithms()
        _check(
            "multi_task",
            {
                "algos": (
                    len(self.algos) >= 1 and len(set(self.algos)) == len(self.algos) and set(self.algos) <= set(valid),
                    f"a list of different algorithms of {valid}",
                ),
                **_budget_rules(self),
                "store_recurrent_state": (isinstance(self.store_recurrent_state, bool), "true or false"),
                "overrides": (set(self.overrides) <= set(self.algos), f"keyed by algorithms of {list(self.algos)}"),
            },
            self,
        )


@dataclass(frozen=True)
class EvaluateStage(_EpisodeStage):
    """Stage 5: the final comparison on fixed, balanced episodes."""

    section: ClassVar[str] = "evaluate"
    seed: int = 1_000_003
    #: Baselines evaluated beside the agents on the same episodes (`algos.baselines.BASELINES`): "random",
    #: "push" (the best constant push, chosen on training episodes), the privileged "scripted" and "oracle"
    #: (the ceiling; on a CPU it costs about as much as the other agents' evaluations together).
    baselines: tuple[str, ...] = ("random", "push", "oracle")

    def __post_init__(self) -> None:
        if isinstance(self.baselines, list | tuple):
            object.__setattr__(self, "baselines", tuple(self.baselines))
        super().__post_init__()

    def _rules(self) -> dict[str, tuple[bool, str]]:
        ok = isinstance(self.baselines, tuple) and len(set(self.baselines)) == len(self.baselines)
        ok = ok and set(self.baselines) <= set(BASELINES)
        return {**super()._rules(), "baselines": (ok, f"a list of different baselines of {list(BASELINES)}")}


SECTIONS = {"single_task": SingleTaskStage, "collect": CollectStage, "multi_task": MultiTaskStage}
SECTIONS["evaluate"] = EvaluateStage


@dataclass(frozen=True)
class PipelineSettings:
    """The `pipeline:` section of an experiment; defaults are the paper's protocol."""

    tasks: tuple[str, ...] = tuple(TASK_NAMES)
    held_out_patients: tuple[str, ...] = ()
    single_task: SingleTaskStage = field(default_factory=SingleTaskStage)
    collect: CollectStage = field(default_factory=CollectStage)
    multi_task: MultiTaskStage = field(default_factory=MultiTaskStage)
    evaluate: EvaluateStage = field(default_factory=EvaluateStage)

    def __post_init__(self) -> None:
        try:
            tasks = tuple(task_spec(t) for t in resolve_tasks(self.tasks))
        except ValueError as err:
            raise ValueError(f"pipeline.tasks = {self.tasks!r} is invalid: {err}") from err
        object.__setattr__(self, "tasks", tasks)
        try:
            held_out = tuple(str(patient_path(p) or p) for p in self.held_out_patients)
        except ValueError as err:
            given = list(self.held_out_patients)
            raise ValueError(f"pipeline.held_out_patients = {given!r} is invalid: {err}") from err
        object.__setattr__(self, "held_out_patients", held_out)

    @property
    def task_names(self) -> list[str]:
        return [task_name(t) for t in self.tasks]

    def task_override(self, name: str | None = None) -> str:
        """The `task=` override of one task (by name), or of them all."""
        chosen = self.tasks if name is None else [self.tasks[self.task_names.index(name)]]
        return f"task={_hydra_literal(list(chosen) if name is None else chosen[0])}"

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> PipelineSettings:
        """From the config's `pipeline:` section, naming unknown keys."""
        values = dict(values or {})
        _no_unknown("pipeline", values, {f.name for f in fields(cls)})
        for name, section in SECTIONS.items():
            options = dict(values.get(name) or {})
            _no_unknown(f"pipeline.{name}", options, {f.name for f in fields(section)})
            values[name] = section(**options)
        return cls(**values)


def _hydra_literal(value) -> str:
    """`value` (str, number, list, dict) in Hydra's override grammar, strings quoted."""
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_hydra_literal(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ",".join(_hydra_literal(v) for v in value) + "]"
    if isinstance(value, str):
        return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return repr(value)


def _no_unknown(where: str, values: dict, known: set[str]) -> None:
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} in {where}; valid options are {sorted(known)}")


def training_patients(env_patients: Any, held_out: tuple[str, ...]) -> tuple[str, ...]:
    """The patients the training stages use: the env config's (all, or a list) minus the held-out ones."""
    chosen = tuple(list_patients()) if env_patients in (None, "all") else tuple(env_patients)
    chosen = tuple(str(patient_path(p) or p) for p in chosen)
    kept = tuple(p for p in chosen if p not in held_out)
    if not kept:
        raise ValueError(f"held-out patients {list(held_out)} leave no training patient of {list(chosen)}")
    return kept


# ------------------------------------------------------------------------------------------ stages
def compose_stage_config(overrides: list[str]) -> dict[str, Any]:
    """`algos.training.compose_config`, also from inside a running Hydra app (scripts/pipeline.py)."""
    from hydra.core.global_hydra import GlobalHydra

    running = GlobalHydra.instance().hydra if GlobalHydra.instance().is_initialized() else None
    if running is None:
        return compose_config(overrides)
    GlobalHydra.instance().clear()
    try:
        return compose_config(overrides)
    finally:
        GlobalHydra.instance().clear()
        GlobalHydra.instance().initialize(running)


def _fingerprint_config(cfg: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in cfg.items() if k not in NOT_FINGERPRINTED}
    out["env"] = {k: v for k, v in cfg.get("env", {}).items() if k != "device"}
    return out


def _checkpoint(run_dir: Path, which: str) -> Path:
    """checkpoints/best.pt (or latest.pt); best falls back to latest if the run never evaluated."""
    best, latest = run_dir / "checkpoints" / "best.pt", run_dir / "checkpoints" / "latest.pt"
    if which == "best" and best.is_file():
        return best
    if latest.is_file():
        return latest
    raise FileNotFoundError(f"{run_dir} has no checkpoints/{which}.pt: its training stage did not finish")


class Pipeline:
    """Runs the stages in order under `run_dir`, skipping finished ones; see the module docstring."""

    def __init__(self, run_dir: str | Path, overrides: list[str], log=print) -> None:
        self.run_dir = Path(run_dir)
        reserved = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") in RESERVED_OVERRIDES]
        if reserved:
            raise ValueError(f"the pipeline sets {RESERVED_OVERRIDES} per stage; remove {reserved} from the overrides")
        self.overrides = list(overrides)
        self.cfg = compose_stage_config([*self.overrides, f"run_dir='{self.run_dir}'"])
        self.settings = PipelineSettings.from_dict(self.cfg.get("pipeline"))
        self.device = str(self.cfg["env"].get("device", "cpu"))
        held_out = self.settings.held_out_patients
        self.patients = training_patients(self.cfg["env"].get("patients", "all"), held_out)
        self.log = log
        self.stages: list[dict[str, Any]] = []

    # -------------------------------------------------------------------------------------- helpers
    def _record(self, name: str, marker: dict[str, Any], cached: bool) -> dict[str, Any]:
        entry = {"stage": name, "status": "cached" if cached else "done", "seconds": marker["seconds"]}
        self.stages.append(entry)
        self.log(f"[pipeline] {name}: {entry['status']} ({marker['seconds']:.1f} s)")
        return marker

    def _run_stage(self, name: str, directory: Path, fingerprint: dict[str, Any], work) -> dict[str, Any]:
        marker = completed(directory, fingerprint)
        if marker is not None:
            return self._record(name, marker, cached=True)
        self.log(f"[pipeline] {name}: running in {directory}")
        start = time.monotonic()
        extra = work() or {}
        return self._record(name, mark_done(directory, name, fingerprint, time.monotonic() - start, **extra), False)

    def _train_stage(
        self,
        name: str,
        run_dir: Path,
        hydra_overrides: list[str],
        total_steps: int,
        time_limit_s: float | None,
        replay: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """One scripts/train.py run as a stage: composed config + the stage's budget, resumed if begun."""
        cfg = compose_stage_config([*self.overrides, *hydra_overrides, f"run_dir='{run_dir}'"])
        cfg["env"]["patients"] = list(self.patients)
        cfg["training"]["total_steps"] = total_steps
        if time_limit_s is not None:
            cfg["training"]["time_limit_s"] = time_limit_s
        cfg["replay"].update(replay or {})
        latest = run_dir / "checkpoints" / "latest.pt"

        def work():
            if latest.is_file():
                counters = load_checkpoint(latest)["counters"]
                if counters["env_steps"] >= cfg["training"]["total_steps"]:
                    return {"env_steps": counters["env_steps"]}  # finished, killed before its marker
                self.log(f"[pipeline] {name}: resuming from {counters['env_steps']} exploration steps")
            result = train({**cfg, "resume": latest.is_file()})
            return {"env_steps": result["counters"]["env_steps"]}

        return self._run_stage(name, run_dir, {"config": _fingerprint_config(cfg)}, work)

    # -------------------------------------------------------------------------------------- stages
    def single_task(self) -> dict[str, dict]:
        stage = self.settings.single_task
        markers = {}
        for task in self.settings.task_names:
            markers[task] = self._train_stage(
                f"single_task/{task}",
                self.run_dir / "single_task" / task,
                [f"algo={stage.algo}", self.settings.task_override(task), *stage.overrides],
                stage.total_steps,
                stage.time_limit_s,
            )
        return markers

    def collect(self, trained: dict[str, dict]) -> dict[str, Path]:
        stage = self.settings.collect
        datasets = {}
        for task, upstream in trained.items():
            directory = self.run_dir / "datasets" / task
            dataset = directory / "dataset"
            checkpoint = _checkpoint(self.run_dir / "single_task" / task, stage.checkpoint)

            def work(checkpoint=checkpoint, dataset=dataset, directory=directory, task=task):
                if dataset.exists():  # left by an interrupted run of this stage (no marker)
                    shutil.rmtree(dataset)
                result = collect_dataset(
                    checkpoint,
                    dataset,
                    stage.episodes,
                    stage.num_envs,
                    stage.seed,
                    device=self.device,
                    demonstrator=stage.demonstrator,
                )
                meta = {"checkpoint": str(checkpoint), "task": task, "transitions": result["transitions"]}
                meta["demonstrator"] = stage.demonstrator
                write_records(directory, {f"single_task_{task}": result["records"]}, meta)
                return {"transitions": result["transitions"]}

            fingerprint = {"collect": asdict(stage), "upstream": upstream["digest"]}
            self._run_stage(f"collect/{task}", directory, fingerprint, work)
            datasets[task] = dataset
        return datasets

    def single_task_report(self, trained: dict[str, dict]) -> dict[str, Any]:
        """The single-task agents on their recorded episodes (the paper's Table 1), or the
        demonstrator's episodes where a demonstrator recorded them (`pipeline.collect.demonstrator`)."""
        directory = self.run_dir / "report" / "single_task"

        def work():
            records: list[dict] = []
            agents = []
            for task in trained:
                by_agent, meta = read_records(self.run_dir / "datasets" / task / "episodes.json")
                records += by_agent[f"single_task_{task}"]
                payload = load_checkpoint(meta["checkpoint"])
                # a demonstrator's episodes owe nothing to the single-task agent's training
                steps = payload["counters"]["env_steps"] if meta.get("demonstrator", "agent") == "agent" else None
                agents.append({"name": task, "checkpoint": meta["checkpoint"], "trained_env_steps": steps})
            env = payload["env_config"]
            meta = {
                "agents": agents,
                "seed": self.settings.collect.seed,
                "held_out": [],  # recorded on the training patients
                "env_config": {**env, "tasks": list(trained)},
            }
            demonstrator = self.settings.collect.demonstrator
            name = f"{self.settings.single_task.algo} (single-task)" if demonstrator == "agent" else demonstrator
            write_report(directory, {name: records}, meta)

        fingerprint = {"upstream": [m["digest"] for m in trained.values()], "collect": asdict(self.settings.collect)}
        return self._run_stage("report/single_task", directory, fingerprint, work)

    def multi_task(self, datasets: dict[str, Path]) -> dict[str, dict]:
        stage = self.settings.multi_task
        seeded = [str(path) for path in datasets.values()]
        markers = {}
        for algo in stage.algos:
            markers[algo] = self._train_stage(
                f"multi_task/{algo}",
                self.run_dir / "multi_task" / algo,
                [f"algo={algo}", self.settings.task_override(), *stage.overrides.get(algo, ())],
                stage.total_steps,
                stage.time_limit_s,
                {"seed_from": seeded, "store_recurrent_state": stage.store_recurrent_state},
            )
        return markers

    def final_report(self, trained: dict[str, dict]) -> dict[str, Any]:
        stage = self.settings.evaluate
        directory = self.run_dir / "report"
        algos = list(trained)
        agents = [str(_checkpoint(self.run_dir / "multi_task" / algo, stage.checkpoint)) for algo in algos]
        names = [*algos, *stage.baselines]
        agents += list(stage.baselines)
        held_out = list(self.settings.held_out_patients)

        def work():
            common = {"names": names, "episodes": stage.episodes, "num_envs": stage.num_envs}
            common.update(device=self.device, seed=stage.seed, tasks="trained", patients="trained")
            run_evaluation(directory, agents, **common)
            if held_out:
                run_evaluation(directory / "held_out", agents, **{**common, "patients": None}, held_out=held_out)
            runs = {algo: self.run_dir / "multi_task" / algo / "metrics.csv" for algo in algos}
            write_learning_curves(runs, directory)

        fingerprint = {"evaluate": asdict(stage), "upstream": [m["digest"] for m in trained.values()]}
        return self._run_stage("report", directory, {**fingerprint, "held_out": held_out}, work)

    # -------------------------------------------------------------------------------------- all
    def run(self) -> dict[str, Any]:
        start = time.monotonic()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        single = self.single_task()
        datasets = self.collect(single)
        self.single_task_report(single)
        multi = self.multi_task(datasets)
        self.final_report(multi)
        summary = {
            "run_dir": str(self.run_dir),
            "overrides": self.overrides,
            "settings": asdict(self.settings),
            "training_patients": list(self.patients),
            "stages": self.stages,
            "seconds": round(time.monotonic() - start, 3),
        }
        atomic_write_text(self.run_dir / "pipeline.json", json.dumps(summary, indent=1) + "\n")
        return summary


def run_pipeline(run_dir: str | Path, overrides: list[str], log=print) -> dict[str, Any]:
    """Run (or continue) the protocol in `run_dir` with these Hydra overrides (e.g. experiment=...)."""
    return Pipeline(run_dir, overrides, log).run()
