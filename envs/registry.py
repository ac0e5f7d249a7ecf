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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import List, Mapping, Optional, Tuple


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
        if task not in self.tasks:
            raise ValueError(f"unknown task {task!r} for suite {self.name!r}; valid tasks: "
                             f"{list(self.tasks)}")
        return task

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


_WALKER_TASKS = ("stand", "walk", "run", "flip")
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
    # Robosuite (implemented in envs/robosuite_env.py): OSC_POSE, 7-d unified actions.
    _robot_suite("robosuite_door", "door", "door", 7, _ROBOTS_TRAIN, _ROBOTS_UNSEEN),
    _robot_suite("robosuite_lift", "lift", "lift", 7, _ROBOTS_TRAIN, _ROBOTS_UNSEEN),
    # The two-arm peg-in-hole task: two arms without grippers (the peg and the hole are the end
    # effectors), 2 x 6 = 12 unified action dims.
    _robot_suite("robosuite_peg_in_hole", "peg_in_hole", "peg_in_hole", 12, _ROBOTS_TRAIN,
                 _ROBOTS_UNSEEN),
]})


def list_suites(kind: Optional[str] = None) -> List[str]:
    """Suite names (optionally only those of one kind, "dmc" or "robosuite")."""
    return [n for n, s in SUITES.items() if kind is None or s.kind == kind]


def get_suite(name: str) -> SuiteSpec:
    try:
        return SUITES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown suite {name!r}; valid suites: {list(SUITES)}") from None
