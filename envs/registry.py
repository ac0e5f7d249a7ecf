"""The embodiment distributions, as plain data.

A suite is one distribution of embodiments (CE-MDP, PEAC paper Sec. 3) plus the tasks defined on it. An
embodiment is described by ``params``: named changes to a base robot. How a parameter is applied is the
env module's business (``envs/dmc.py`` keeps a table from parameter name to a model-array or MJCF edit),
so a later suite that changes morphology (e.g. ``{"torso_length": 1.2}``) or mixes robots (``robot`` and
``action_dim`` per embodiment) is a new entry here plus, at most, one new entry in that table.

Ids: training embodiments are 0..N-1 in table order, unseen (evaluation) ones follow as N.. in their
order. The DMC values are the paper's appendix table (PEAC, NeurIPS 2024, Table "app_tasks").

Actions live in one unified space of ``suite.action_dim`` dims; each embodiment has its native
``action_dim`` and :class:`envs.actions.ActionProjector` maps between the two.

Morphology and mixed-robot suites (PEAC appendix, "more varying and challenging embodiment
distributions"; the MJCF edits are in ``envs/morph.py``):

* ``walker_length``: the walker's LEFT foot sole, as a multiple of the standard half-length 0.1
  (``walker.xml``). The paper takes the setting from Zhang et al. 2020 and prints no values; ours span
  0.5x-2x: train {0.5, 0.75, 1.0, 1.5, 2.0}, unseen {0.625, 0.875, 1.25, 1.75} (our choice: the extremes
  halve and double the sole, the unseen values interpolate between training ones, as in walker_mass).
* ``cheetah_torso_length``: the cheetah's torso length (standard 1.0, ``cheetah.xml``); thighs and head
  move with its ends. No values in the paper either; ours: train {0.6, 0.8, 1.0, 1.2, 1.4}, unseen
  {0.7, 0.9, 1.1, 1.3} (our choice, in the same pattern). Tasks as URLB defines them.
* ``walker_cheetah``: walkers of mass 0.4 and 1.6 and cheetahs of mass 0.4 and 1.6 (the paper's set).
  The paper names no unseen embodiments; ours are the standard walker and cheetah (mass 1.0).
* ``walker_humanoid``: one standard walker and one standard humanoid (the paper's set; no unseen ones).

In a mixed suite every embodiment names its ``robot`` (the DMC domain), and a task is a PAIR, one task
per robot in the suite's robot order, joined by "+": ``walker_stand+cheetah_run`` gives the walkers
``stand`` and the cheetahs ``run``. ``suite.tasks`` lists the paper's pairs (the default task set of
``protocol``); ``check_task`` accepts any pair of valid robot tasks. The unified action size is the
largest robot's; a smaller robot uses the first ``action_dim`` dims and ignores the rest.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Dict, List, Mapping, Optional, Tuple

PAIR_SEP = "+"   # joins the robot tasks of a mixed suite's task: walker_stand+cheetah_run

# What an agent can learn from on each suite kind (the config's model.obs values): DMC and A1 render
# frames and also give the whole state vector without rendering; a robosuite env's state vector is the
# arms' proprioception only (no object or door state, envs/robosuite_env.py proprio_state), so its
# suites serve frames alone.
KIND_OBSERVATIONS: Mapping[str, Tuple[str, ...]] = MappingProxyType(
    {"dmc": ("pixels", "state"), "robosuite": ("pixels",), "a1": ("pixels", "state")})


@dataclass(frozen=True)
class EmbodimentSpec:
    id: int
    name: str                      # e.g. "mass_0.4" or "Panda"
    params: Mapping[str, float]    # e.g. {"mass": 0.4}; {} for the base robot of a robot-mix suite
    train: bool
    action_dim: int                # native action size
    robot: Optional[str] = None    # robot model in suites that mix robots (robosuite: "Panda")

    @property
    def split(self) -> str:
        return "train" if self.train else "unseen"

    @property
    def scale(self) -> Optional[float]:
        """The single scale factor of a one-parameter embodiment (mass / damping), else None."""
        if len(self.params) == 1:
            return float(next(iter(self.params.values())))
        return None


@dataclass(frozen=True)
class SuiteSpec:
    name: str
    kind: str                      # "dmc" | "robosuite"
    domain: str                    # "walker", "quadruped", "door", ...
    param: Optional[str]           # the parameter that varies ("mass", "damping") or None
    tasks: Tuple[str, ...]
    camera: Optional[int]          # default camera index (None: the env module decides)
    embodiments: Tuple[EmbodimentSpec, ...]
    action_dim: int                # unified action size
    pretrain_task: Optional[str] = None   # the task whose dynamics reward-free pre-training uses
    # mixed-robot suites: robot -> its tasks, in the order a pair task names them (None: one robot)
    robot_tasks: Optional[Mapping[str, Tuple[str, ...]]] = None

    @property
    def observations(self) -> Tuple[str, ...]:
        """The observations an agent can learn from on this suite (model.obs values, KIND_OBSERVATIONS)."""
        return KIND_OBSERVATIONS[self.kind]

    @property
    def robots(self) -> List[str]:
        """Robots (DMC domains) of the suite, in first-appearance order."""
        return list(dict.fromkeys(e.robot or self.domain for e in self.embodiments))

    def robot_of(self, eid) -> str:
        e = self.embodiment(eid)
        return e.robot or self.domain

    @property
    def train_ids(self) -> List[int]:
        return [e.id for e in self.embodiments if e.train]

    @property
    def unseen_ids(self) -> List[int]:
        return [e.id for e in self.embodiments if not e.train]

    @property
    def all_ids(self) -> List[int]:
        return [e.id for e in self.embodiments]

    @property
    def num_train(self) -> int:
        return len(self.train_ids)

    @property
    def num_embodiments(self) -> int:
        return len(self.embodiments)

    def embodiment(self, eid) -> EmbodimentSpec:
        if isinstance(eid, bool) or not isinstance(eid, (int,)) and not hasattr(eid, "__index__"):
            raise TypeError(f"embodiment id must be an int, got {eid!r}; valid ids for suite "
                            f"{self.name!r}: {self._ids_text()}")
        eid = int(eid)
        if not 0 <= eid < len(self.embodiments):
            raise ValueError(f"unknown embodiment id {eid} for suite {self.name!r}; valid ids: "
                             f"{self._ids_text()}")
        return self.embodiments[eid]

    def embodiment_by_scale(self, value: float) -> EmbodimentSpec:
        """The embodiment whose (single) parameter equals ``value`` (e.g. mass 1.4)."""
        for e in self.embodiments:
            if e.scale is not None and abs(e.scale - float(value)) < 1e-9:
                return e
        scales = [e.scale for e in self.embodiments]
        raise ValueError(f"unknown {self.param or 'scale'} {value!r} for suite {self.name!r}; "
                         f"valid values: {scales}")

    def resolve_ids(self, which) -> List[int]:
        """'train' | 'unseen' | 'all' | '0,2' | [0, 2] -> list of ids (validated)."""
        if isinstance(which, str):
            key = which.strip().lower()
            if key == "train":
                return self.train_ids
            if key == "unseen":
                return self.unseen_ids
            if key == "all":
                return self.all_ids
            try:
                ids = [int(x) for x in key.split(",") if x.strip() != ""]
            except ValueError:
                raise ValueError(f"cannot read embodiment selection {which!r}; use 'train', "
                                 f"'unseen', 'all' or comma-separated ids from "
                                 f"{self._ids_text()}") from None
        else:
            ids = [int(x) for x in which]
        if not ids:
            raise ValueError(f"empty embodiment selection {which!r} for suite {self.name!r}")
        for i in ids:
            self.embodiment(i)
        return ids

    def check_task(self, task: str) -> str:
        if self.robot_tasks is not None and task not in self.tasks:
            self.split_task(task)                    # any valid pair; raises with the choices
            return task
        if task not in self.tasks:
            raise ValueError(f"unknown task {task!r} for suite {self.name!r}; valid tasks: "
                             f"{list(self.tasks)}")
        return task

    def split_task(self, task: str) -> Dict[str, str]:
        """A pair task -> {robot: robot task}; a single-robot suite's task -> {domain: task}."""
        if self.robot_tasks is None:
            self.check_task(task)
            return {self.domain: task}
        robots = list(self.robot_tasks)
        example = PAIR_SEP.join(f"{r}_{self.robot_tasks[r][0]}" for r in robots)
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a pair like {example!r} for suite {self.name!r}")
        parts = task.split(PAIR_SEP)
        out: Dict[str, str] = {}
        for part in parts:
            robot = next((r for r in robots if part.startswith(r + "_")), None)
            if robot is None:
                raise ValueError(f"task {task!r}: {part!r} names no robot of suite {self.name!r}; "
                                 f"robots: {robots}; a task is one 'robot_task' per robot joined "
                                 f"by {PAIR_SEP!r}, e.g. {example!r}; paper pairs: "
                                 f"{list(self.tasks)}")
            sub = part[len(robot) + 1:]
            if sub not in self.robot_tasks[robot]:
                raise ValueError(f"task {task!r}: unknown {robot} task {sub!r}; valid {robot} "
                                 f"tasks: {list(self.robot_tasks[robot])}")
            if robot in out:
                raise ValueError(f"task {task!r} names robot {robot!r} twice; e.g. {example!r}")
            out[robot] = sub
        if list(out) != robots:
            raise ValueError(f"task {task!r} must name every robot of suite {self.name!r} once, "
                             f"in the order {robots}, e.g. {example!r}")
        return out

    def task_for(self, eid, task: str) -> str:
        """The task the embodiment ``eid`` runs under the suite task ``task`` (a pair picks its robot's)."""
        return self.split_task(task)[self.robot_of(eid)]

    def _ids_text(self) -> str:
        return (f"0..{len(self.embodiments) - 1} (train {self.train_ids}, unseen "
                f"{self.unseen_ids})")


def _scaled_suite(name, domain, param, tasks, camera, action_dim, train, unseen, pretrain_task):
    embs = []
    for i, v in enumerate(list(train) + list(unseen)):
        embs.append(EmbodimentSpec(id=i, name=f"{param}_{float(v)}",
                                   params=MappingProxyType({param: float(v)}),
                                   train=i < len(train), action_dim=action_dim))
    return SuiteSpec(name=name, kind="dmc", domain=domain, param=param, tasks=tuple(tasks),
                     camera=camera, embodiments=tuple(embs), action_dim=action_dim,
                     pretrain_task=pretrain_task)


def _robot_suite(name, domain, task, action_dim, train_robots, unseen_robots):
    embs = []
    for i, r in enumerate(list(train_robots) + list(unseen_robots)):
        embs.append(EmbodimentSpec(id=i, name=r, params=MappingProxyType({}),
                                   train=i < len(train_robots), action_dim=action_dim, robot=r))
    return SuiteSpec(name=name, kind="robosuite", domain=domain, param="robot", tasks=(task,),
                     camera=None, embodiments=tuple(embs), action_dim=action_dim,
                     pretrain_task=task)


def _mixed_suite(name, robot_tasks, pairs, action_dims, train, unseen, param=None):
    """train / unseen: (robot, params dict) per embodiment; names are robot[_param_value]."""
    embs = []
    for i, (robot, params) in enumerate(list(train) + list(unseen)):
        label = "_".join([robot] + [f"{k}_{float(v)}" for k, v in params.items()])
        embs.append(EmbodimentSpec(id=i, name=label,
                                   params=MappingProxyType({k: float(v) for k, v in params.items()}),
                                   train=i < len(train), action_dim=action_dims[robot], robot=robot))
    pair_names = tuple(PAIR_SEP.join(f"{r}_{t}" for r, t in zip(robot_tasks, p)) for p in pairs)
    return SuiteSpec(name=name, kind="dmc", domain=name, param=param, tasks=pair_names,
                     camera=None, embodiments=tuple(embs),
                     action_dim=max(action_dims[r] for r in robot_tasks),
                     pretrain_task=pair_names[0],
                     robot_tasks=MappingProxyType({r: tuple(t) for r, t in robot_tasks.items()}))


def _a1_suite(name, unseen=()):
    """A1-disabled (envs/a1.py): embodiment i has joint i failed (zero torque). Joint labels are
    FR/FL/RR/RL x hip/thigh/calf; ``unseen`` labels move to the unseen split (ids after the train ones)."""
    labels = [f"{leg}_{part}" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")]
    order = [j for j, lab in enumerate(labels) if lab not in unseen] + [labels.index(u) for u in unseen]
    embs = tuple(EmbodimentSpec(id=i, name=f"failed_{labels[j]}",
                                params=MappingProxyType({"failed_joint": j, "torque_scale": 0.0}),
                                train=i < len(labels) - len(unseen), action_dim=12)
                 for i, j in enumerate(order))
    return SuiteSpec(name=name, kind="a1", domain="a1", param="failed_joint",
                     tasks=("run", "climb", "leap", "crawl", "tilt"), camera=None,
                     embodiments=embs, action_dim=12, pretrain_task="run")


_WALKER_TASKS = ("stand", "walk", "run", "flip")
_CHEETAH_TASKS = ("run", "run_backward", "flip", "flip_backward")
_HUMANOID_TASKS = ("stand", "walk", "run")
_DMC_ACTION_DIMS = {"walker": 6, "cheetah": 6, "humanoid": 21}
_QUADRUPED_TASKS = ("stand", "walk", "run", "jump")
_ROBOTS_TRAIN = ("Panda", "IIWA", "Kinova3")
_ROBOTS_UNSEEN = ("Jaco",)

SUITES: Mapping[str, SuiteSpec] = MappingProxyType({s.name: s for s in [
    # PEAC appendix table: walker-mass m in {0.2, 0.6, 1.0, 1.4, 1.8}, unseen {0.4, 0.8, 1.2, 1.6}
    _scaled_suite("walker_mass", "walker", "mass", _WALKER_TASKS, 0, 6,
                  (0.2, 0.6, 1.0, 1.4, 1.8), (0.4, 0.8, 1.2, 1.6), "stand"),
    # quadruped-mass m in {0.4, 0.8, 1.0, 1.4}, unseen {0.6, 1.2}
    _scaled_suite("quadruped_mass", "quadruped", "mass", _QUADRUPED_TASKS, 2, 12,
                  (0.4, 0.8, 1.0, 1.4), (0.6, 1.2), "stand"),
    # quadruped-damping l in {0.2, 0.6, 1.0, 1.4, 1.8}, unseen {0.4, 0.8, 1.2, 1.6}
    _scaled_suite("quadruped_damping", "quadruped", "damping", _QUADRUPED_TASKS, 2, 12,
                  (0.2, 0.6, 1.0, 1.4, 1.8), (0.4, 0.8, 1.2, 1.6), "stand"),
    # Morphology suites (module doc; lengths are multiples of the standard, edited in the MJCF)
    _scaled_suite("walker_length", "walker", "foot_length", _WALKER_TASKS, 0, 6,
                  (0.5, 0.75, 1.0, 1.5, 2.0), (0.625, 0.875, 1.25, 1.75), "stand"),
    _scaled_suite("cheetah_torso_length", "cheetah", "torso_length", _CHEETAH_TASKS, 0, 6,
                  (0.6, 0.8, 1.0, 1.2, 1.4), (0.7, 0.9, 1.1, 1.3), "run"),
    # Mixed robots (PEAC appendix tables "Walker-Cheetah" and "Walker-Humanoid", their task pairs)
    _mixed_suite("walker_cheetah", {"walker": _WALKER_TASKS, "cheetah": _CHEETAH_TASKS},
                 [("stand", "run"), ("run", "run"), ("flip", "run"), ("flip", "flip")],
                 _DMC_ACTION_DIMS,
                 [("walker", {"mass": 0.4}), ("walker", {"mass": 1.6}),
                  ("cheetah", {"mass": 0.4}), ("cheetah", {"mass": 1.6})],
                 [("walker", {"mass": 1.0}), ("cheetah", {"mass": 1.0})], param="mass"),
    _mixed_suite("walker_humanoid", {"walker": _WALKER_TASKS, "humanoid": _HUMANOID_TASKS},
                 [(w, h) for w in ("stand", "walk", "run") for h in ("stand", "walk", "run")],
                 _DMC_ACTION_DIMS, [("walker", {}), ("humanoid", {})], []),
    # Robosuite (implemented in envs/robosuite_env.py): OSC_POSE, 7-d unified actions.
    _robot_suite("robosuite_door", "door", "door", 7, _ROBOTS_TRAIN, _ROBOTS_UNSEEN),
    _robot_suite("robosuite_lift", "lift", "lift", 7, _ROBOTS_TRAIN, _ROBOTS_UNSEEN),
    # The two-arm peg-in-hole task: two arms without grippers (the peg and the hole are the end
    # effectors), 2 x 6 = 12 unified action dims.
    _robot_suite("robosuite_peg_in_hole", "peg_in_hole", "peg_in_hole", 12, _ROBOTS_TRAIN,
                 _ROBOTS_UNSEEN),
    # A1-disabled (envs/a1.py): 12 embodiments, one failed joint each, all in training (the paper's);
    # the held-out variant trains on 9 and keeps one hip, one thigh and one calf unseen
    _a1_suite("a1_disabled"),
    _a1_suite("a1_disabled_heldout", unseen=("FL_hip", "RR_thigh", "RL_calf")),
]})


def list_suites(kind: Optional[str] = None) -> List[str]:
    """Suite names (optionally only those of one kind, "dmc" or "robosuite")."""
    return [n for n, s in SUITES.items() if kind is None or s.kind == kind]


def get_suite(name: str) -> SuiteSpec:
    try:
        return SUITES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown suite {name!r}; valid suites: {list(SUITES)}") from None
