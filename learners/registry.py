"""The one registry of model names: dynamics variants, heads, and how to build and (de)serialise each.

Every module that needs a variant or head name imports it from here; nothing else spells the list
out. Importing this module is cheap (no torch): the builders import the model classes when called,
so ``loco --help``, the report and tyro's ``Literal`` choices do not load torch.

Names:
    observation model  ``bnn_obs`` (the paper's observation-space BNN ``o_t, a_t -> o_{t+1}``; trained by
                       ``loco learn`` and evaluated by ``loco eval-dynamics``, not a planner model);
    dynamics variants  ``bnn`` (black-box delta MLP), ``bnn_si`` (black-box acceleration MLP through
                       the LNNs' semi-implicit Euler), ``lnn_fd`` (DeLaN, forward-dynamics loss,
                       Cholesky solve), ``lnn_diag`` (same, eigendecomposition solve), ``lnn_eig`` (same loss, the
                       head outputs M's eigenbasis P (Householder) and eigenvalues), ``lnn_id``
                       (DeLaN, joint inverse + forward dynamics loss), ``lnn_com`` (reduced torso-CoM
                       LNN), ``lnn_contact`` (lnn_fd with a contact-structured F = sum J_foot^T lambda);
    heads              ``estimator``, ``actuator``, ``dreamer`` (π_θ, r_θ, V_θ);
    the expert         ``expert`` (the PPO actor, a store variant like the others);
    plan controllers   every dynamics variant plus ``expert``, ``policy`` (π_θ alone), ``oracle``
                       (MPPI over MuJoCo).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Literal, get_args

if TYPE_CHECKING:
    from torch import nn

    from learners.models.base import DynamicsModel

DynamicsVariant = Literal["bnn", "bnn_si", "lnn_fd", "lnn_diag", "lnn_eig", "lnn_id", "lnn_com", "lnn_contact",
                          "bnn_act", "bnn_si_act", "lnn_fd_act", "lnn_contact_act"]
AblationVariant = Literal["lnn_fd_act1", "lnn_fd_act_pin"]
ObsVariant = Literal["bnn_obs"]
HeadName = Literal["estimator", "actuator", "dreamer"]
LearnVariant = Literal[DynamicsVariant, AblationVariant, ObsVariant, HeadName]
Baseline = Literal["expert", "policy", "oracle"]
PlanVariant = Literal[DynamicsVariant, Baseline]

DYNAMICS_VARIANTS: tuple[str, ...] = get_args(DynamicsVariant)
"""Learned dynamics models, in the order reports and tables list them."""
ABLATIONS: tuple[str, ...] = get_args(AblationVariant)
"""Study-only dynamics variants (``loco learn --variant`` / ``eval-dynamics`` / ``plan`` take them; ``--all``
and the demo do not): ``lnn_fd_act1`` (``lnn_fd_act`` with one 20 ms sub-step), ``lnn_fd_act_pin``
(``lnn_fd_act`` with the M-prior pin, ``mass_prior_weight`` 1)."""
ALL_DYNAMICS: tuple[str, ...] = (*DYNAMICS_VARIANTS, *ABLATIONS)
"""Every registered dynamics variant (:func:`make_model` builds each)."""

Input = Literal["torque", "action"]
INPUTS: dict[str, Input] = {v: ("action" if v.endswith(("_act", "_act1", "_act_pin")) else "torque")
                            for v in ALL_DYNAMICS}
"""What each dynamics variant takes as ``u`` (a registered property; everything that feeds a model reads
it through :func:`input_of`): ``"torque"``: the joint torque held over the step (the logged mean
actuator torque in training and open-loop evaluation; the actuator's torque at the step's start state
in the planner's world); ``"action"``: the policy action, which the model turns into torque itself
(``bnn_act``: the MLP sees the action; the others: the simulator's PD law + the MJCF's passive joint
forces at every integrator sub-step, ``LNNConfig.actuator == "pd"``). ``lnn_com`` takes its 36-wide CoM
context (listed as ``"torque"``: the torque is part of it)."""
ACT_OVERRIDES: dict[str, dict[str, Any]] = {
    "bnn_act": {},
    "bnn_si_act": {"actuator": "pd", "substeps": 4},
    "lnn_fd_act": {"actuator": "pd", "substeps": 4, "substep_terms": "actuator"},
    "lnn_fd_act1": {"actuator": "pd", "substeps": 1},
    "lnn_fd_act_pin": {"actuator": "pd", "substeps": 4, "substep_terms": "actuator", "mass_prior_weight": 1.0},
    "lnn_contact_act": {"actuator": "pd", "substeps": 4, "substep_terms": "actuator"},
}
"""Config fields each action-fed variant sets over its torque-fed base's default config."""
BASE_OF: dict[str, str] = {"bnn_act": "bnn", "bnn_si_act": "bnn_si", "lnn_fd_act": "lnn_fd", "lnn_fd_act1": "lnn_fd",
                           "lnn_fd_act_pin": "lnn_fd", "lnn_contact_act": "lnn_contact"}
"""The torque-fed variant whose model class and loss each action-fed variant uses."""


def input_of(variant: str) -> Input:
    """What ``variant`` takes as ``u``: ``"torque"`` or ``"action"`` (see :data:`INPUTS`)."""
    check(variant, ALL_DYNAMICS)
    return INPUTS[variant]


def base_of(variant: str) -> str:
    """The model family of a dynamics variant (itself for the torque-fed ones, see :data:`BASE_OF`)."""
    return BASE_OF.get(variant, variant)
OBS_VARIANTS: tuple[str, ...] = get_args(ObsVariant)
"""Observation-space dynamics models (predict the next observation, not the state)."""
EVAL_VARIANTS: tuple[str, ...] = (*DYNAMICS_VARIANTS, *OBS_VARIANTS, *ABLATIONS)
"""Everything ``loco eval-dynamics`` compares."""
HEADS: tuple[str, ...] = get_args(HeadName)
"""The estimator, actuator network and dreamer heads."""
LEARN_VARIANTS: tuple[str, ...] = (*DYNAMICS_VARIANTS, *OBS_VARIANTS, *HEADS)
"""Everything ``loco learn --all`` trains."""
BASELINES: tuple[str, ...] = get_args(Baseline)
"""Controllers that are not MPPI over a learned model."""
PLAN_VARIANTS: tuple[str, ...] = (*DYNAMICS_VARIANTS, *BASELINES)
"""Every controller ``loco plan --variant`` runs."""
EXPERT = "expert"
"""Store name of the PPO expert."""
STORE_VARIANTS: tuple[str, ...] = (*LEARN_VARIANTS, *ABLATIONS, EXPERT)
"""Everything the checkpoint store holds and :func:`build` rebuilds."""
FULL_STATE_FORWARD: tuple[str, ...] = ("bnn", "bnn_si", "lnn_fd", "lnn_diag", "lnn_eig", "lnn_contact", "bnn_act",
                                        "bnn_si_act", "lnn_fd_act", "lnn_fd_act1", "lnn_fd_act_pin", "lnn_contact_act")
"""Full-state forward models (open-loop rollout training applies to these)."""
LNN_FULL: tuple[str, ...] = ("lnn_fd", "lnn_diag", "lnn_eig", "lnn_id", "lnn_contact", "lnn_fd_act", "lnn_fd_act1",
                             "lnn_fd_act_pin", "lnn_contact_act")
"""Full-order Lagrangian variants (a mass matrix over all 18 coordinates)."""
GO1_ONLY: tuple[str, ...] = ("lnn_contact", "bnn_si_act", "lnn_fd_act", "lnn_fd_act1", "lnn_fd_act_pin",
                              "lnn_contact_act")
"""Variants tied to the Go1 full state (n_q = 18, n_u = 12: they use the robot's foot kinematics)."""


def check(name: str, allowed: tuple[str, ...] = LEARN_VARIANTS) -> str:
    """``name`` if it is in ``allowed``, else a ``ValueError`` listing the choices."""
    if name not in allowed:
        kind = "dynamics variant" if allowed in (DYNAMICS_VARIANTS, ALL_DYNAMICS) else "variant"
        raise ValueError(f"unknown {kind} {name!r}; choose one of {', '.join(allowed)}")
    return name


def config_class(variant: str) -> type:
    """The frozen dataclass config type of ``variant``."""
    check(variant, STORE_VARIANTS)
    variant = base_of(variant)
    if variant in ("bnn", "bnn_si"):
        from learners.models.bnn import BNNConfig

        return BNNConfig
    if variant == "bnn_obs":
        from learners.models.bnn import ObsBNNConfig

        return ObsBNNConfig
    if variant in DYNAMICS_VARIANTS:
        from learners.models.lagrangian import LNNConfig

        return LNNConfig
    from learners import heads

    return {"estimator": heads.EstimatorConfig, "actuator": heads.ActuatorConfig, "dreamer": heads.DreamerConfig}[
        variant
    ]


def default_config(variant: str, hidden: int = 256) -> Any:
    """The config ``loco learn`` trains for ``variant`` (Go1 sizes, two hidden layers of ``hidden``)."""
    check(variant, STORE_VARIANTS)
    if variant in ACT_OVERRIDES:
        return dataclasses.replace(default_config(base_of(variant), hidden), **ACT_OVERRIDES[variant])
    h = (hidden, hidden)
    if variant in DYNAMICS_VARIANTS:
        from learners.models.lnn import GO1_Q_FEATURE_INDEX, LNNCoM

        if variant == "lnn_com":
            return LNNCoM.default_config(hidden=h)
        if variant == "lnn_id":
            # F_theta must not see u with the inverse-dynamics loss (it could cancel B u, see LNNID)
            return config_class(variant)(hidden=h, q_feature_index=GO1_Q_FEATURE_INDEX, force_inputs=("q", "qd"))
        return config_class(variant)(hidden=h, q_feature_index=GO1_Q_FEATURE_INDEX)
    if variant == "actuator":
        return config_class(variant)()
    if variant == "bnn_obs":  # widths and columns are set from the data set (learners.train.ObsDynamicsTask)
        return config_class(variant)(hidden=h)
    if variant == "dreamer":  # r_θ and V_θ see the previous action and the gait clock (issue 15)
        return config_class(variant)(hidden=h, context=True)
    return config_class(variant)(hidden=h)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A frozen dataclass config as a JSON-ready dict (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v

    return {f.name: plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def config_from_dict(cls: type, d: dict[str, Any]) -> Any:
    """Rebuild a frozen dataclass config from its JSON dict (lists -> tuples, unknown keys dropped)."""
    names = {f.name for f in dataclasses.fields(cls)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in names}
    return cls(**kw)


def make_model(variant: str, cfg: Any = None) -> DynamicsModel:
    """Build a dynamics model by variant name from a config object (class defaults when ``None``).

    Args:
        variant: one of :data:`DYNAMICS_VARIANTS`.
        cfg: a ``BNNConfig`` / ``LNNConfig`` / dict, or ``None`` for the class defaults (Go1 sizes;
            ``lnn_com``: its CoM defaults). A config of the other family is converted by copying
            shared fields (e.g. an ``LNNConfig`` gives a BNN with the same n_q, n_u, hidden, dt).
            The variant fixes ``solve`` (``lnn_diag`` -> "eig"), ``actuated`` (``lnn_com`` ->
            False) and the action-fed variants their :data:`ACT_OVERRIDES` by ``dataclasses.replace``.
    """
    from learners.models import bnn, lnn
    from learners.models.base import coerce_config

    check(variant, ALL_DYNAMICS)
    if variant in ACT_OVERRIDES:  # the variant fixes its input fields, as lnn_diag fixes its solve
        if cfg is None:
            cfg = default_config(variant)
        base = base_of(variant)
        cfg = dataclasses.replace(coerce_config(cfg, bnn.BNNConfig if base.startswith("bnn") else lnn.LNNConfig),
                                  **ACT_OVERRIDES[variant])
        variant = base
    if variant == "bnn":
        return bnn.BNN(coerce_config(cfg, bnn.BNNConfig))
    if variant == "bnn_si":
        return bnn.BNNSI(coerce_config(cfg, bnn.BNNConfig))
    if variant == "lnn_com" and cfg is None:
        return lnn.LNNCoM(lnn.LNNCoM.default_config())
    if variant == "lnn_eig":  # M = S P Lambda P^T S from the head (learners/models/lagrangian_eig.py)
        from learners.models.lagrangian_eig import LNNEig

        return LNNEig(coerce_config(cfg, lnn.LNNConfig))
    cls = {"lnn_fd": lnn.LNNFD, "lnn_diag": lnn.LNNDiag, "lnn_id": lnn.LNNID, "lnn_com": lnn.LNNCoM,
           "lnn_contact": lnn.LNNContact}[variant]
    return cls(coerce_config(cfg, lnn.LNNConfig))


def build(variant: str, model_cfg: Any = None) -> nn.Module:
    """Build an untrained module by name: a dynamics variant, a head or the PPO expert's actor.

    Args:
        variant: one of :data:`STORE_VARIANTS`.
        model_cfg: a config object, its JSON dict (as stored in a checkpoint; ``{}``: the class
            defaults), or ``None`` for the class defaults. What ``loco learn`` trains is
            ``build(variant, default_config(variant))``. The expert's is its actor spec dict
            (``learners.ppo.actor_spec.spec_to_config``).
    """
    check(variant, STORE_VARIANTS)
    if variant == EXPERT:
        from learners.ppo.actor_spec import build_actor

        return build_actor(dict(model_cfg or {}))
    if model_cfg is None or (isinstance(model_cfg, dict) and not model_cfg):
        cfg = None if variant in ALL_DYNAMICS else config_class(variant)()
    elif isinstance(model_cfg, dict):
        cfg = config_from_dict(config_class(variant), model_cfg)
    else:
        cfg = model_cfg
    if variant in ALL_DYNAMICS:
        return make_model(variant, cfg)
    if variant == "bnn_obs":
        from learners.models.bnn import ObsBNN

        return ObsBNN(cfg)
    from learners import heads

    cls = {"estimator": heads.StateEstimator, "actuator": heads.ActuatorNet, "dreamer": heads.DreamerHeads}[variant]
    return cls(cfg)


__all__ = [
    "ABLATIONS",
    "ACT_OVERRIDES",
    "ALL_DYNAMICS",
    "BASELINES",
    "BASE_OF",
    "DYNAMICS_VARIANTS",
    "EVAL_VARIANTS",
    "EXPERT",
    "FULL_STATE_FORWARD",
    "GO1_ONLY",
    "HEADS",
    "INPUTS",
    "LEARN_VARIANTS",
    "LNN_FULL",
    "OBS_VARIANTS",
    "PLAN_VARIANTS",
    "STORE_VARIANTS",
    "AblationVariant",
    "Baseline",
    "DynamicsVariant",
    "HeadName",
    "Input",
    "LearnVariant",
    "ObsVariant",
    "PlanVariant",
    "base_of",
    "build",
    "check",
    "config_class",
    "config_from_dict",
    "config_to_dict",
    "default_config",
    "input_of",
    "make_model",
]
