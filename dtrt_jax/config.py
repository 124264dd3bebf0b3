"""Every configuration of the package as a frozen dataclass; the one place for defaults.

The CLI (tyro) builds these from flags; experiments store ``dataclasses.asdict(cfg)`` beside their results.
Units are SI (m, s, N, kg) unless a field name says otherwise. Each subsystem owns one section below.

Every config checks itself when it is built (``__post_init__``, so also after ``dataclasses.replace`` and
``from_dict``): each field's type from its annotation (numbers finite, integers integral) and each class's
ranges (``check``). A bad value raises :class:`ConfigError`, a ``ValueError`` whose message starts with
``Class.field``.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import math
import numbers
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def to_json(cfg: Any) -> str:
    """A config dataclass (or a plain dict of them) as a stable JSON string."""
    obj = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg
    return json.dumps(obj, sort_keys=True)


def plain(cfg: Any) -> dict:
    """A config dataclass as the JSON values a file gives back (tuples as lists): what a meta.json read from
    disk compares equal to."""
    return json.loads(to_json(cfg))


def from_dict(cls: type, d: dict, name: str | None = None) -> Any:
    """Rebuild a (possibly nested) config dataclass from ``dataclasses.asdict`` output.

    Unknown keys are an error naming the key, so a stale or hand-edited config is not silently dropped;
    so is anything but a dict (e.g. a JSON list) where a config belongs, named by ``name`` (the field it
    was read from, e.g. ``"model_config"``; nested configs add their field: ``"model_config.branch"``).
    Lists become tuples (JSON has no tuples; the dataclasses are frozen and hashable).
    """
    where = name or cls.__name__
    if not isinstance(d, dict):
        raise ValueError(
            f"{where}: expected an object (a JSON dict of {cls.__name__}'s fields), got {type(d).__name__}"
        )
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(fields)
    if unknown:
        raise ValueError(f"{where}: unknown {cls.__name__} field(s) {sorted(map(str, unknown))}")
    kwargs = {}
    for key, value in d.items():
        sub = _dataclass_type(fields[key].type)
        if sub is not None:
            kwargs[key] = from_dict(sub, value, f"{where}.{key}")
        elif isinstance(value, list):
            kwargs[key] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def _dataclass_type(ftype: Any) -> type | None:
    if isinstance(ftype, str):
        ftype = globals().get(ftype)
    return ftype if isinstance(ftype, type) and dataclasses.is_dataclass(ftype) else None


# --------------------------------------------------------------------------------------------------------
# validation: one layer for every config
# --------------------------------------------------------------------------------------------------------


class ConfigError(ValueError):
    """A config field with an impossible value; ``str(e)`` is ``"<Class>.<field> <problem>"``."""

    def __init__(self, cls_name: str, field: str, problem: str):
        self.cls_name, self.field, self.problem = cls_name, field, problem
        super().__init__(f"{cls_name}.{field} {problem}")


_DEFERRED = contextvars.ContextVar("dtrt_jax_config_deferred", default=False)


@contextlib.contextmanager
def deferred_validation() -> Iterator[None]:
    """Build configs inside without checking them; check the result with :func:`validate` afterwards.

    The CLI parser builds nested configs field by field and would wrap a refusal in its own multi-line box
    naming internal prefixes; deferring lets the CLI report it as one line with the flag's name.
    """
    token = _DEFERRED.set(True)
    try:
        yield
    finally:
        _DEFERRED.reset(token)


def validate(cfg: Any, on_error: Callable[[ConfigError, tuple[str, ...]], None] | None = None) -> None:
    """Check ``cfg`` and every config nested in its fields, innermost first.

    on_error(error, path): called with the first refusal and the field path from ``cfg`` to the config that
    refused (e.g. ``("dcgt",)``) instead of raising it.
    """

    def walk(obj, path):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v) and not isinstance(v, type):
                walk(v, (*path, f.name))
        if isinstance(obj, Checked):
            try:
                obj.validate()
            except ConfigError as e:
                if on_error is None:
                    raise
                on_error(e, path)

    walk(cfg, ())


SEED_MAX = 2**31 - 1
"""the largest seed of any config: every field named ``seed`` or ``*_seed`` is an integer in [0, SEED_MAX].
Seeds reach ``jax.random.key`` (int64 only), ``np.random.default_rng`` (no negatives), ``jnp.asarray`` with
x64 off (int32: the Ma & Cheng controller's key) and ``seed + 1``; this range is safe on all of them."""


def is_seed(name: str) -> bool:
    """Whether a config field is a PRNG seed (range-checked by :class:`Checked`): ``seed`` or ``*_seed``."""
    return name == "seed" or name.endswith("_seed")


class Checked:
    """Mixin of every config: type and finiteness checks from the annotations, the range of every seed
    (:data:`SEED_MAX`), then the class's ``check``."""

    def __post_init__(self) -> None:
        if not _DEFERRED.get():
            self.validate()

    def validate(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            _check_type(self, f.name, f.type, value)
            if is_seed(f.name) and _is_int(value) and not 0 <= value <= SEED_MAX:
                raise ConfigError(
                    type(self).__name__,
                    f.name,
                    f"must be an integer in [0, {SEED_MAX}] (a seed), got {value}",
                )
        self.check()

    def check(self) -> None:
        """Range checks of this class (none by default)."""


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def is_real(x) -> bool:
    """A real number (int, float, numpy scalar), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _check_type(obj, name: str, annotation: Any, value: Any) -> None:
    """Check a value against a simple annotation string ("int", "float | None", "tuple[float, ...]")."""
    ann = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    ann = ann.replace(" ", "")
    if ann.endswith("|None"):
        if value is None:
            return
        ann = ann[: -len("|None")]
    if ann.startswith("tuple[") and ann.endswith("]"):
        parts = ann[6:-1].split(",")
        if not isinstance(value, tuple):
            raise ConfigError(type(obj).__name__, name, f"must be a tuple, got {value!r}")
        if parts[-1] != "...":
            if len(value) != len(parts):
                raise ConfigError(
                    type(obj).__name__, name, f"must have {len(parts)} values, got {len(value)}"
                )
        elif len(parts) == 2:
            parts = [parts[0]] * len(value)
        for p, v in zip(parts, value, strict=False):
            _check_scalar(obj, name, p, v, value)
    else:
        _check_scalar(obj, name, ann, value, value)


def _check_scalar(obj, name: str, kind: str, v: Any, whole: Any) -> None:
    problem = None
    if kind == "int" and not _is_int(v):
        problem = "an integer"
    elif kind == "float" and not (is_real(v) and math.isfinite(v)):
        problem = "a finite number"
    elif kind == "bool" and not isinstance(v, bool):
        problem = "true or false"
    elif kind == "str" and not isinstance(v, str):
        problem = "a string"
    if problem:
        raise ConfigError(type(obj).__name__, name, f"must be {problem}, got {whole!r}")


_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    ">0": (lambda x: x > 0, "> 0"),
    ">=0": (lambda x: x >= 0, ">= 0"),
    ">=1": (lambda x: x >= 1, ">= 1"),
    "[0,1)": (lambda x: 0 <= x < 1, "in [0, 1)"),
    "[0,1]": (lambda x: 0 <= x <= 1, "in [0, 1]"),
}


def require(obj: Any, rule: str, *names: str) -> None:
    """Raise :class:`ConfigError` for the first field of ``names`` (every entry, for a tuple) breaking
    ``rule``: one of ``>0``, ``>=0``, ``>=1``, ``[0,1)``, ``[0,1]``, ``choice:a|b``, ``ordered`` (a
    (lo, hi) pair with lo <= hi)."""
    for name in names:
        v = getattr(obj, name)
        if rule.startswith("choice:"):
            options = tuple(rule[7:].split("|"))
            if v not in options:
                raise ConfigError(type(obj).__name__, name, f"must be one of {list(options)}, got {v!r}")
        elif rule == "ordered":
            if not v[0] <= v[1]:
                raise ConfigError(
                    type(obj).__name__, name, f"must be a range (lo, hi) with lo <= hi, got {v!r}"
                )
        else:
            test, text = _RULES[rule]
            if not all(test(x) for x in (v if isinstance(v, tuple) else (v,))):
                raise ConfigError(type(obj).__name__, name, f"must be {text}, got {v!r}")


def refuse(obj: Any, name: str, problem: str) -> None:
    """Raise :class:`ConfigError` for field ``name`` of ``obj`` (cross-field checks)."""
    raise ConfigError(type(obj).__name__, name, problem)


# --------------------------------------------------------------------------------------------------------
# data: Traj100k-style generator and windowing (DESIGN §4.1)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Traj100kGeneratorConfig(Checked):
    """The Traj100k-style generator (DESIGN §4.1): a kinematic end-effector driven by a noisy P servo.

    Defaults are calibrated so that the reference predictors on the RT protocol land on the targets of the
    data issue (see the README's calibration table for the measured values).
    """

    n: int = 100_000
    """number of trajectories kept (runs that time out are discarded and replaced)"""
    seed: int = 0
    physics_hz: int = 100
    """rate of the Euler integration of the commanded twist"""
    record_hz: int = 20
    """nominal rate of the recorded samples (stored as the file's `frequency`)"""
    substeps: int = 5
    """physics steps per recorded sample (physics_hz / record_hz in an ideal recording)"""
    substep_jitter: int = 5
    """extra physics steps per sample, U{0..jitter}: the original GUI-mode recording inserted a variable
    number of steps between samples"""
    servo_gain: float = 0.5
    """proportional gain of the pose servo, 1/s (twist = gain * pose error). The published generator's servo
    has gain 1 on an arm whose own velocity loop slows it; on a kinematic body 0.5 gives the original's
    trajectory lengths and predictor errors (calibration in the README)"""
    twist_noise: float = 0.5
    """elementwise multiplicative twist noise: twist *= 1 + twist_noise * U(-1, 1), fresh every sample"""
    twist_lag_s: float = 0.0
    """time constant of a first-order lag on the commanded twist (the arm's velocity loop); 0 = none"""
    lateral_amp: float = 0.25
    """amplitude of a smooth low-frequency lateral velocity disturbance perpendicular to the start-target
    line, as a fraction of the servo's current speed (the arm's kinematics bend the path slightly)"""
    lateral_hz: float = 0.3
    """frequency scale of that disturbance"""
    max_lin_speed: float = 1.7
    """Franka Panda Cartesian translation limit, m/s"""
    max_ang_speed: float = 2.5
    """Franka Panda Cartesian rotation limit, rad/s"""
    start_mean: tuple[float, float, float] = (0.23, 0.0, 0.51)
    start_std: tuple[float, float, float] = (0.10, 0.19, 0.12)
    cube_x: tuple[float, float] = (0.1, 0.9)
    cube_y: tuple[float, float] = (-0.4, 0.4)
    cube_z: float = 0.02
    """height of the cube centre above the table, m"""
    backoff: float = 0.05
    """pre-grasp distance from the cube along the approach axis, m"""
    stop_l1: float = 0.05
    """stop when the L1 distance to the pre-grasp target is below this, m"""
    max_samples: int = 200
    """discard runs longer than this many recorded samples"""
    chunk: int = 8192
    """trajectories simulated per compiled call (memory bound)"""

    def check(self) -> None:
        require(self, ">=1", "n", "physics_hz", "record_hz", "substeps", "max_samples", "chunk")
        require(self, ">=0", "substep_jitter", "twist_noise", "twist_lag_s", "lateral_amp", "lateral_hz")
        require(self, ">=0", "start_std", "backoff")
        require(self, ">0", "servo_gain", "max_lin_speed", "max_ang_speed", "stop_l1")
        require(self, "ordered", "cube_x", "cube_y")


@dataclasses.dataclass(frozen=True)
class WindowConfig(Checked):
    """The evaluation protocol (DESIGN §4.1, RT's released code)."""

    t_obs: int = 8
    t_fut: int = 12
    stride: int = 2
    """subsample the recording by this factor (20 Hz -> 10 Hz); training uses every offset"""
    test_fraction: float = 0.1
    val_fraction: float = 0.02
    """share of the training trajectories held out for validation (best-checkpoint selection); the test
    split is never looked at during training"""
    split_seed: int = 0
    """seed of the by-trajectory train/validation/test split"""

    def check(self) -> None:
        require(self, ">=1", "t_fut", "stride")
        if self.t_obs < 2:
            refuse(
                self, "t_obs", f"must be >= 2 (velocity and acceleration need two steps), got {self.t_obs}"
            )
        require(self, "[0,1)", "test_fraction", "val_fraction")


# --------------------------------------------------------------------------------------------------------
# control: DCGT role allocation (DESIGN §6)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DCGTConfig(Checked):
    """DCGT role allocation and the admittance reference model (paper eq. 5-9, DESIGN §6).

    Defaults are the paper's values. Matrices are diagonal here: the diagonals are given, positions first
    then velocities (``2*dof`` entries) for the state weights, one entry per axis for M, D, K, R (the same
    value on every axis). Build full-matrix parameters with ``dtrt_jax.control.dcgt.DCGTParams`` directly.
    """

    dof: int = 3
    """Cartesian axes of the reference model (3: translation of the end-effector)"""
    mass: float = 10.0
    """M per axis, kg"""
    damping: float = 100.0
    """D per axis, N s/m"""
    stiffness: float = 200.0
    """K per axis, N/m (spring anchored at the blended reference)"""
    q_hh: tuple[float, ...] = (1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4)
    """diagonal of Q_hh (human's weight on the error [e, de]), 2*dof entries"""
    q_hr: tuple[float, ...] = (0.0,) * 6
    q_rh: tuple[float, ...] = (0.0,) * 6
    q_rr: tuple[float, ...] = (1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4)
    r_h: float = 5e-4
    """R_h = r_h * I (human effort weight), 1/N^2"""
    r_r: float = 1e-4
    """R_r = r_r * I (robot effort weight), 1/N^2"""
    alpha: float = 0.3
    """slope of kappa(||f_h||), 1/N"""
    kappa_max: float = 0.999
    """smooth upper bound of kappa; K_p,r grows like (1-kappa)^(-1/2): record it with every result"""
    norm_eps: float = 1e-3
    """epsilon of the smooth force norm sqrt(f'f + eps^2) - eps, N (finite gradient at f = 0)"""
    control_hz: float = 100.0
    """rate of the admittance loop (gains, closed-loop discretisation)"""
    predictor_hz: float = 50.0
    """rate of the intent predictor feeding the references"""
    solver: str = "diagonal"
    """CARE solver for the gains: "diagonal" (exact per-axis closed form, needs diagonal M, D, K, Q, R and
    both players acting through the same input) or "general" (batched structured doubling)"""
    velocity_gain: float = 0.0
    """K_v, N s/m: velocity tracking added to the robot's feedback, −2(1 − κ) K_v (ẋ − ẋ_ref): K_v when the
    robot leads (κ = ½), ~0 while the human guides. Not in the paper (0, the default here, is its law); the
    online estimator sets 1000 (`RuntimeConfig`): with forecasts re-anchored at the measured arm every
    20 ms, the paper's velocity weight (Q 1e-4, K_d,r 4.3 N s/m) leaves the commanded velocity lagging the
    forecast by M/D = 0.1 s, and a robot leading on its own forecasts overshoots the goal. The price: a
    static reference away from the arm is approached with the slow time constant (D + K_d,r + K_v)/(K +
    K_p,r) (4.5 s at κ = ½ and K_v = 1000)"""
    kappa_fixed: float | None = None
    """κ held at this value in [½, 1) instead of κ(‖f_h‖) (a fixed-role variant for ablations and sweeps;
    None: the paper's force-driven κ)"""
    velocity_fade: float = 1.0
    """p of the velocity tracking's fade with the human's authority, (2(1 − κ))^p K_v (1: linear, the
    online estimator's law so far; larger p keeps it while the robot leads, κ ≈ ½, and lets it vanish once
    the human guides)"""
    uncertainty_gain: float = 0.0
    """β of the uncertainty-aware role weight (`control.dcgt.uncertainty_role_weights`; not in the paper,
    0 = its law): the robot's authority σ(−α‖f_h‖) scaled by (σ_h²/σ_r²)^β, capped at ½, from the branches'
    predictive variances σ_r², σ_h² (the controller must supply them)"""
    spread_floor: float = 1e-8
    """m², added to both predictive variances before their ratio (a forecast that is certain to float32
    precision does not make the ratio infinite)"""

    def check(self) -> None:
        require(self, ">=1", "dof")
        require(self, ">=0", "uncertainty_gain")
        require(self, ">0", "velocity_fade")
        require(self, ">0", "spread_floor")
        for name in ("q_hh", "q_hr", "q_rh", "q_rr"):
            if len(getattr(self, name)) != 2 * self.dof:
                refuse(
                    self, name, f"must have 2*dof = {2 * self.dof} entries, got {len(getattr(self, name))}"
                )
        require(self, ">=0", "q_hh", "q_hr", "q_rh", "q_rr", "damping", "stiffness", "alpha", "velocity_gain")
        require(self, ">0", "mass", "r_h", "r_r", "control_hz", "predictor_hz", "norm_eps")
        if self.kappa_fixed is not None and not 0.5 <= self.kappa_fixed < 1.0:
            refuse(self, "kappa_fixed", f"must be in [0.5, 1) or None, got {self.kappa_fixed}")
        if not 0.5 < self.kappa_max < 1.0:
            refuse(self, "kappa_max", f"must lie in (0.5, 1), got {self.kappa_max}")
        require(self, "choice:diagonal|general", "solver")


# --------------------------------------------------------------------------------------------------------
# models: DTRT branches and baselines (DESIGN §5)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TransformerCVAEConfig(Checked):
    """One DTRT branch: a Transformer CVAE with a per-step GMM head (DESIGN §5.1)."""

    d_model: int = 64
    d_pos: int = 16
    """sinusoidal positional-encoding channels concatenated to the projected features"""
    n_heads: int = 4
    d_ff: int = 128
    n_past_layers: int = 2
    n_future_layers: int = 1
    n_decoder_layers: int = 2
    latent_dim: int = 16
    conv_kernel: int = 3
    """temporal convolution over the past, combined with Z as the decoder's input"""
    n_components: int = 1
    """mixture components per step. On the generated Traj100k set one component with w_kl = 4 gave the best
    most-likely accuracy (3-epoch runs, README): Z carries the multi-modality, the Gaussian the noise"""
    covariance: str = "diag"
    """GMM covariance per component: "diag" or "full" (Cholesky)"""
    output: str = "displacement"
    """what each step's GMM is over: "displacement" (per-step displacement, integrated to positions, as RT
    integrates velocities) or "position" (the position relative to the last observation, directly)"""
    absolute_position: bool = False
    """append standardised absolute positions to the inputs (pHRC branches, DESIGN §4.2)"""
    w_kl: float = 4.0
    """KL weight (β > 1 keeps Z from encoding the future's noise, so decoding at the prior mean -- the
    most-likely prediction -- stays close to the conditional mean; best-of-20 still ~0.6 x ML)"""
    w_nll: float = 1.0
    kl_anneal_steps: int = 2000
    """w_kl ramps linearly from 0 over this many steps"""
    free_bits: float = 0.5
    """floor (nats) under the batch-mean KL: below it the KL term has no gradient"""

    def check(self) -> None:
        require(self, ">=1", "d_model", "n_heads", "d_ff", "n_past_layers", "n_future_layers")
        require(self, ">=1", "n_decoder_layers", "latent_dim", "conv_kernel", "n_components")
        require(self, ">=0", "d_pos", "w_kl", "w_nll", "kl_anneal_steps", "free_bits")
        if self.d_pos >= self.d_model:
            refuse(
                self,
                "d_pos",
                f"must be < d_model = {self.d_model} (the features get d_model - d_pos channels)",
            )
        if self.d_model % self.n_heads:
            refuse(self, "n_heads", f"must divide d_model = {self.d_model}, got {self.n_heads}")
        require(self, "choice:diag|full", "covariance")
        require(self, "choice:displacement|position", "output")


@dataclasses.dataclass(frozen=True)
class DTRTConfig(Checked):
    """DTRT: a robot branch on obstacle-free motion ([x, ẋ] features) and a human branch on guided motion
    ([x, ẋ, f_h]); on Traj100k only the robot branch exists (no force)."""

    branch: TransformerCVAEConfig = TransformerCVAEConfig()
    role: str = "robot"
    """which branch this checkpoint is: "robot" or "human" (the human branch reads the extra channels)"""

    def check(self) -> None:
        require(self, "choice:robot|human", "role")


@dataclasses.dataclass(frozen=True)
class RTConfig(Checked):
    """Robot Trajectron (Song et al., ICRA 2024), the published model (DESIGN §5.3, models/baselines/rt.py).

    Defaults are the released configuration (config/config.json of the authors' code). Positions are
    scaled by ``position_scale`` ("×15 units") before everything; the state is standardised by fixed stds.
    """

    history_dim: int = 32
    """LSTM history encoder size"""
    future_dim: int = 32
    """bidirectional LSTM future encoder size (per direction)"""
    n_classes: int = 25
    """one categorical latent with this many classes (N = 1, K = 25)"""
    prior_hidden: int = 32
    """hidden layer of the p(z|x) MLP (q(z|x,y) is a single linear layer, as released)"""
    decoder_dim: int = 128
    """GRU decoder size"""
    position_scale: float = 15.0
    """positions (and so velocities, accelerations) are multiplied by this"""
    state_std: tuple[float, float, float] = (3.0, 2.0, 1.0)
    """fixed standardisation of [p_rel, v, a] in scaled units"""
    kl_weight: float = 100.0
    kl_weight_start: float = 0.0
    kl_crossover: int = 400
    """the KL weight rises sigmoidally from kl_weight_start to kl_weight, centred on this step"""
    kl_sigmoid_divisor: float = 4.0
    """the sigmoid's width is kl_crossover / kl_sigmoid_divisor steps"""
    kl_min: float = 0.07
    """floor (nats) under the batch-mean KL"""
    z_logit_clip_start: float = 0.05
    z_logit_clip_final: float = 5.0
    z_logit_clip_crossover: int = 300
    z_logit_clip_divisor: float = 5.0
    """training clips the zero-mean latent logits to ±c(step), c rising sigmoidally"""
    log_p_max: float = 6.0
    """per-step clamp (from above) of the mixture log-likelihood"""
    mutual_info_weight: float = 1.0
    """weight of the mutual-information term I(x; z) under p(z|x), added to the ELBO"""
    mse_weight: float = 1.0
    """weight of the winner-takes-all velocity MSE"""
    rnn_dropout: float = 0.25
    """dropout on the encoders' outputs (keep probability 0.75 in the release)"""
    mlp_dropout: float = 0.1
    """dropout in the p(z|x) MLP (keep probability 0.9)"""

    def check(self) -> None:
        require(self, ">=1", "history_dim", "future_dim", "n_classes", "prior_hidden", "decoder_dim")
        require(self, ">0", "position_scale", "state_std", "kl_sigmoid_divisor", "z_logit_clip_divisor")
        require(self, ">0", "z_logit_clip_start", "z_logit_clip_final")
        require(
            self, ">=0", "kl_weight", "kl_weight_start", "kl_crossover", "kl_min", "z_logit_clip_crossover"
        )
        require(self, ">=0", "mutual_info_weight", "mse_weight")
        require(self, "[0,1)", "rnn_dropout", "mlp_dropout")


@dataclasses.dataclass(frozen=True)
class LSTMFCConfig(Checked):
    """LSTM+FC (Franceschi et al., IROS 2023): stacked LSTM -> SiLU -> FC -> SiLU -> FC to all future
    positions at once (models/baselines/lstm_fc.py). Defaults are the published sizes."""

    hidden: int = 250
    n_layers: int = 3
    fc_per_output: int = 100
    """the intermediate FC layer has fc_per_output x 3 units (Franceschi: 100 per output dimension)"""

    def check(self) -> None:
        require(self, ">=1", "hidden", "n_layers", "fc_per_output")


@dataclasses.dataclass(frozen=True)
class TrajTransformerConfig(Checked):
    """Trajectory Transformer (Giuliari et al., ICPR 2020), sized for Traj100k
    (models/baselines/traj_transformer.py). The original is d_model 512, 6 + 6 layers, 8 heads, d_ff 2048
    (~44M parameters) for ETH/UCY; here 4 + 4 layers of d_model 128, 8 heads, d_ff 512: 1,853,572
    parameters (about 6x DTRT's default branch, 298,764), for Traj100k's smooth, near-straight motion."""

    d_model: int = 128
    n_heads: int = 8
    d_ff: int = 512
    n_encoder_layers: int = 4
    n_decoder_layers: int = 4
    dropout: float = 0.1

    def check(self) -> None:
        require(self, ">=1", "d_model", "n_heads", "d_ff", "n_encoder_layers", "n_decoder_layers")
        if self.d_model % self.n_heads:
            refuse(self, "n_heads", f"must divide d_model = {self.d_model}, got {self.n_heads}")
        require(self, "[0,1)", "dropout")


# --------------------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainConfig(Checked):
    """Optimisation and bookkeeping. The optimiser is one of (``training/state.make_optimizer``):

    - ``adamw_cosine``: AdamW, linear warm-up then cosine decay to 1% of ``lr``, global-norm clip
      ``clip_norm`` (DTRT; uses warmup_steps, weight_decay, clip_norm);
    - ``adam_exp``: Adam with ``lr * lr_decay**step`` and element-wise gradient clip ``clip_value``
      (Robot Trajectron's released optimiser);
    - ``adam_geometric``: Adam with ``lr`` decayed geometrically per epoch from 1 to ``decay_final`` over
      the first ``decay_fraction`` of training, then held (Franceschi's LSTM: 1 -> 0.05 over 30 of 50 epochs);
    - ``auto`` (default): the model's published optimiser (``models/registry.PUBLISHED_OPTIMIZER``:
      adam_exp for rt, adam_geometric for lstm_fc, adamw_cosine otherwise). ``dtrt train`` and the
      experiments record the resolved name; ``make_optimizer`` without a model name reads it as adamw_cosine.
    """

    seed: int = 0
    batch_size: int = 256
    epochs: int = 10
    """10 epochs of the default 100k set (6,890 steps) is the shipped checkpoint's recipe: ~25 min on 2 CPU
    cores"""
    lr: float = 1e-3
    optimizer: str = "auto"
    """auto | adamw_cosine | adam_exp | adam_geometric (see the class docstring)"""
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    clip_norm: float = 1.0
    lr_decay: float = 0.9999
    """adam_exp: per-step learning-rate factor"""
    clip_value: float = 1.0
    """adam_exp: element-wise gradient clip"""
    decay_final: float = 0.05
    """adam_geometric: final learning-rate factor"""
    decay_fraction: float = 0.6
    """adam_geometric: share of the epochs over which the factor falls to decay_final"""
    steps_per_call: int = 50
    """training steps fused into one compiled call (lax.scan): one dispatch per outer step"""
    eval_every: int = 1400
    """evaluate on the validation windows and checkpoint every this many steps"""
    eval_samples: int = 20
    """N of the best-of-N validation metric"""

    def check(self) -> None:
        require(self, ">=1", "batch_size", "epochs", "steps_per_call", "eval_every", "eval_samples")
        require(self, ">0", "lr", "clip_norm", "clip_value", "decay_final")
        require(self, ">=0", "warmup_steps", "weight_decay")
        require(self, "[0,1]", "decay_fraction")
        if not 0 < self.lr_decay <= 1:
            refuse(self, "lr_decay", f"must be in (0, 1], got {self.lr_decay}")
        require(self, "choice:auto|adamw_cosine|adam_exp|adam_geometric", "optimizer")


# --------------------------------------------------------------------------------------------------------
# sim: MJX UR5 pHRC simulation (DESIGN §7)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class UR5Config(Checked):
    """The UR5 (CB-series) model that `dtrt_jax.sim.ur5.make_model` builds with MjSpec (DESIGN §7).

    Kinematics and link masses are UR's published values (fixed in `sim/ur5.py`); these are the choices
    around them. Joint servos are MuJoCo position actuators (torque = kp (u - q) - kv qd, with the
    implicit integrator treating kv implicitly) plus gravity compensation routed through the actuators, so
    the per-joint torque limits (150 N m x3, 28 N m x3) bound servo + gravity torque together.
    """

    timestep: float = 0.002
    """physics step, s (500 Hz)"""
    integrator: str = "implicitfast"
    """MuJoCo integrator: implicitfast (stiff servo damping integrated implicitly) or euler"""
    solver_iterations: int = 1
    """constraint-solver iterations; 1 keeps mjx.step free of while_loop, hence reverse-mode differentiable
    (contacts only happen in failures, and joint limits are never reached on the task)"""
    ls_iterations: int = 4
    """line-search iterations (MJX runs all of them under vmap)"""
    kp: tuple[float, ...] = (4000.0, 4000.0, 4000.0, 800.0, 800.0, 800.0)
    """joint servo stiffness, N m/rad"""
    kv: tuple[float, ...] = (200.0, 200.0, 200.0, 30.0, 30.0, 30.0)
    """joint servo damping, N m s/rad"""
    armature: tuple[float, ...] = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
    """reflected rotor inertia of the gear motors, kg m^2"""
    joint_damping: tuple[float, ...] = (0.5, 0.5, 0.5, 0.1, 0.1, 0.1)
    """viscous joint friction, N m s/rad"""
    n_obstacles: int = 2
    """mocap obstacle capsules in the model; body i is of class i % 2 (0 low, 1 high)"""
    obstacle_radius: float = 0.04
    """radius of every obstacle capsule, m"""
    obstacle_half_length: tuple[float, float] = (0.15, 0.45)
    """half-length of the cylindrical part of the (low, high) capsules, m; the scene sets the height of
    the top by sinking the capsule into the floor (the floor does not collide)"""
    ft_mass: float = 0.3
    """FT300S force/torque sensor body, kg (75 mm diameter, 37.5 mm)"""
    handle_mass: float = 0.2
    """handle below the sensor, kg"""
    handle_length: float = 0.08
    """cylindrical length of the handle capsule, m"""
    handle_radius: float = 0.02
    collide_floor: bool = False
    """also collide the tool and wrist with the floor (off: the task never goes near it; saves MJX work)"""

    def check(self) -> None:
        require(self, ">0", "timestep", "obstacle_radius", "obstacle_half_length", "handle_length")
        require(self, ">0", "handle_radius")
        require(self, ">=1", "solver_iterations", "ls_iterations")
        require(self, ">=0", "kp", "kv", "armature", "joint_damping", "n_obstacles", "ft_mass", "handle_mass")


@dataclasses.dataclass(frozen=True)
class InnerControlConfig(Checked):
    """Damped-least-squares differential IK at the control rate, feeding the joint position servos."""

    ik_damping: float = 0.01
    """lambda of dq = J^T (J J^T + lambda^2 I)^-1 e (m-equivalent)"""
    ik_iterations: int = 2
    """DLS iterations per 100 Hz tick, warm-started from the previous joint command"""
    joint_speed_limit: float = 3.14159
    """|dq/dt| limit of the joint command, rad/s (UR5: 180 deg/s)"""

    def check(self) -> None:
        require(self, ">=0", "ik_damping")
        require(self, ">=1", "ik_iterations")
        require(self, ">0", "joint_speed_limit")


@dataclasses.dataclass(frozen=True)
class HumanConfig(Checked):
    """The simulated human (`sim/human.py`); each (lo, hi) is a uniform range sampled per episode."""

    stiffness: tuple[float, float] = (400.0, 1000.0)
    """K_h of the arm impedance f_h = D_h (xd_h - xd) + K_h (x_h - x) (paper eq. 13), N/m"""
    damping: tuple[float, float] = (20.0, 50.0)
    """D_h, N s/m"""
    reaction_time: tuple[float, float] = (0.15, 0.35)
    """delay from noticing an obstacle to starting the detour, s"""
    reaction_distance: tuple[float, float] = (0.25, 0.35)
    """distance along the path from the robot's leading wrist/tool part to an obstacle's surface at which the
    human notices it, m"""
    clearance: tuple[float, float] = (0.07, 0.12)
    """intended clearance of the detour beyond contact (tool against obstacle), m"""
    ramp_in: tuple[float, float] = (0.5, 0.8)
    """duration of the minimum-jerk move onto the detour, s"""
    ramp_out: tuple[float, float] = (0.8, 1.2)
    """duration of the minimum-jerk return to the nominal path, s"""
    pass_margin: tuple[float, float] = (0.04, 0.08)
    """the detour ends when the robot's trailing wrist/tool part is this far past the obstacle's far side
    along the path, m"""
    visual_gain: tuple[float, float] = (2.0, 4.0)
    """k_v of the human's visual correction of the detour offset, 1/s (see `sim/human.py`)"""
    force_limit: float = 60.0
    """saturation of |f_h|, N"""
    over_max_top: float = 0.40
    """obstacles whose top is below this height (m) are passed over, taller ones around"""
    full_time: bool = False
    """the human guides along its whole intended path (eq. 13 all the time, ``guiding`` always True), for
    methods with full-time human guidance (Cremer, Ma & Cheng: the robot has no task of its own); default:
    only during detours (the robot leads otherwise)"""

    tremor_frequency: tuple[float, float] = (6.0, 12.0)
    """physiological hand tremor: its frequency, Hz, drawn per episode. Source: Lakie et al. 2015, J Physiol
    593(19):4411-4422 (physiological hand tremor has a clear peak between 6 and 12 Hz)"""
    tremor_acceleration: tuple[float, float] = (0.0015, 0.035)
    """peak tremor acceleration at that frequency, in g, drawn log-uniformly per episode (0 0: no tremor).
    Source: Wade, Gresty & Findley 1982, Arch Neurol 39(6):358-362 (97 normal subjects: 0.0015-0.035 g peak
    at the dominant frequency, modal 0.01 g). As a displacement of the hand target a / (2πf)²: 3-240 µm"""
    holding_damping: float = 6.45
    """B of the relaxed hand holding the handle while the human does not guide, f_h = −B ẋ (plus tremor),
    N s/m (0: the hand exerts nothing). Source: van Beek, Bergmann Tiest, Mugge & Kappers 2015, Sci Rep
    5:18004 (hand on a HapticMaster handle, mass-damper-spring fit: B = 6.45 N s/m in their example trial)"""
    pace_offset: tuple[float, float] = (0.0, 0.0)
    """the human's own clock: its intended path is the nominal one at (t − offset) · rate, offset drawn per
    episode, s. Off by default: no published value for how far a guiding human's plan lags or leads a
    robot's; a lag of a simple reaction time, 0.21-0.23 s (Woods et al. 2015, Front Hum Neurosci 9:131), is
    a sensitivity setting (`sim_presets`)"""
    pace_rate: tuple[float, float] = (1.0, 1.0)
    """the rate of the human's clock, drawn per episode. Off by default: no published between-trial
    variability of movement time for this task was found (timing variability grows in proportion to
    duration, Schmidt et al. 1979, Psychol Rev 86(5), without a usable constant here)"""
    relax_rate: float = 0.0
    """1/s: while the handle stays within ``relax_error`` of the hand target, the arm's stiffness and damping
    relax at this rate towards ``relax_floor`` of their values (and recover at the same rate otherwise).
    Off by default: no published time constant or ratio of this adaptation was found (Franklin et al. 2008,
    J Neurosci 28:11165, describe co-contraction falling over trials, not within one); the impedance model
    already lowers f_h as the robot follows x_h. A sensitivity setting (`sim_presets`)"""
    relax_floor: float = 0.5
    """the fraction of the arm's impedance left when fully relaxed"""
    relax_error: float = 0.01
    """m: the tracking error under which the human relaxes"""

    def check(self) -> None:
        ranges = ("stiffness", "damping", "reaction_time", "reaction_distance", "clearance", "ramp_in")
        ranges += ("ramp_out", "pass_margin", "visual_gain", "tremor_frequency", "tremor_acceleration")
        ranges += ("pace_offset", "pace_rate")
        require(self, ">=0", *ranges)
        require(self, "ordered", *ranges)
        require(self, ">0", "force_limit", "pace_rate", "relax_error")
        require(self, ">=0", "holding_damping", "relax_rate", "relax_floor")
        if self.relax_floor > 1.0:
            refuse(self, "relax_floor", f"must be in [0, 1], got {self.relax_floor}")


@dataclasses.dataclass(frozen=True)
class SensorConfig(Checked):
    """What the robot measures. Force: the FT reading (handle weight compensated) + bias + white noise, per
    100 Hz sample. Position: the joint encoders quantised to ``encoder_counts`` per turn through the DH
    kinematics. Velocity: the backward difference of the measured positions, low-passed."""

    noise_std: float = 0.3
    """N per axis"""
    bias_max: float = 0.5
    """per-episode bias U(-b, b) per axis, N"""
    encoder_counts: int = 2**18
    """joint encoder counts per turn (0: exact joint angles). UR publishes no count for the CB3's absolute
    joint encoders; 2^18 (a common absolute-encoder size) puts the tool's step at ≤ 0.02 mm over the
    UR5's 0.85 m reach, inside its published ±0.1 mm pose repeatability (UR5 technical specification)"""
    velocity_tau: float = 0.008
    """s: the measured end-effector velocity is the backward difference of the measured positions over the
    control period, through a first-order low-pass of this time constant (0: the exact J q̇). UR documents
    no method for actual_qd; one servo period of the CB3 (8 ms at its 125 Hz, UR's client library and
    script manual) is the time constant used"""

    def check(self) -> None:
        require(self, ">=0", "noise_std", "bias_max", "encoder_counts", "velocity_tau")


@dataclasses.dataclass(frozen=True)
class SceneConfig(Checked):
    """The fixed task and the randomised obstacles (`sim/scene.py`)."""

    start: tuple[float, float, float] = (0.45, -0.40, 0.25)
    """end-effector start in the robot base frame, m"""
    goal: tuple[float, float, float] = (0.45, 0.40, 0.25)
    nominal_duration: float = 8.0
    """duration of the minimum-jerk nominal path start -> goal, s (0.8 m: mean speed 0.1 m/s)"""
    n_active: int = 1
    """obstacles on the path in an avoid episode (at most UR5Config.n_obstacles // 2)"""
    p_high: float = 0.5
    """probability that an obstacle is of the high class (passed around) rather than low (passed over)"""
    along: tuple[float, float] = (0.3, 0.58)
    """obstacle position as a fraction of the path length. On this sideways path the UR5's wrist leads the
    tool by up to 0.12 m near the start and trails it by up to 0.19 m near the goal, so an obstacle closer
    to either end could not be passed before the goal (or would touch the arm at the start)"""
    lateral_jitter: float = 0.01
    """horizontal offset of the obstacle axis from the path, U(-j, j), m"""
    low_top: tuple[float, float] = (0.16, 0.22)
    """height of the top of a low obstacle above the floor, m"""
    high_top: tuple[float, float] = (0.65, 0.80)
    min_separation: float = 0.25
    """minimum distance along the path between two active obstacles, m"""

    def check(self) -> None:
        require(self, ">0", "nominal_duration")
        require(self, ">=0", "n_active", "lateral_jitter", "min_separation", "low_top", "high_top")
        require(self, "[0,1]", "p_high", "along")
        require(self, "ordered", "along", "low_top", "high_top")


@dataclasses.dataclass(frozen=True)
class ImpedanceConfig(Checked):
    """Plain impedance (admittance) controller: M e'' + D e' + K e = f_h about the nominal reference.

    Per-axis values as the paper's reference model (DESIGN §6)."""

    mass: float = 10.0
    damping: float = 100.0
    stiffness: float = 200.0

    def check(self) -> None:
        require(self, ">0", "mass")
        require(self, ">=0", "damping", "stiffness")


@dataclasses.dataclass(frozen=True)
class SimConfig(Checked):
    """One batched pHRC episode (`sim/episode.py`): rates, length and the parts above."""

    duration: float = 10.0
    """episode length, s"""
    physics_hz: int = 500
    control_hz: int = 100
    predictor_hz: int = 50
    goal_tolerance: float = 0.02
    """the goal counts as reached when |x - goal| < this, m"""
    record_series: bool = True
    """keep the 100 Hz time series in the Episode (False: outcomes only, e.g. for benchmarks)"""
    ur5: UR5Config = UR5Config()
    inner: InnerControlConfig = InnerControlConfig()
    human: HumanConfig = HumanConfig()
    sensor: SensorConfig = SensorConfig()
    scene: SceneConfig = SceneConfig()

    def check(self) -> None:
        require(self, ">0", "duration", "goal_tolerance")
        require(self, ">=1", "physics_hz", "control_hz", "predictor_hz")


SIM_PRESETS = ("published", "ideal", "reaction_lag", "relaxing")
"""named worlds of `sim_preset`"""


def sim_preset(name: str, base: SimConfig = SimConfig()) -> SimConfig:
    """``base`` with a named human and sensing: "published" (``base`` as it is: the defaults take tremor,
    the holding hand's damping and UR5-like sensing from published values, `HumanConfig`, `SensorConfig`);
    "ideal" (the world of the earlier results: no tremor, a hand that exerts nothing while not guiding,
    exact joint angles and velocities); "reaction_lag" (sensitivity: the human's plan lags the robot's
    nominal path by a simple visual reaction time, 0.213-0.231 s, Woods et al. 2015); "relaxing"
    (sensitivity, unsourced: the arm relaxes to half its impedance at 1/s while the robot follows)."""
    rep = dataclasses.replace
    if name == "published":
        return base
    if name == "ideal":
        human = rep(base.human, tremor_acceleration=(0.0, 0.0), holding_damping=0.0)
        return rep(base, human=human, sensor=rep(base.sensor, encoder_counts=0, velocity_tau=0.0))
    if name == "reaction_lag":
        return rep(base, human=rep(base.human, pace_offset=(0.213, 0.231)))
    if name == "relaxing":
        return rep(base, human=rep(base.human, relax_rate=1.0, relax_floor=0.5))
    raise ValueError(f"unknown sim preset {name!r}; known: {list(SIM_PRESETS)}")


@dataclasses.dataclass(frozen=True)
class PHRCMetricConfig(Checked):
    """Thresholds of the pHRC metrics (DESIGN §8)."""

    f_h_min: float = 1.0
    """samples with |f_h| below this (N) are left out of theta, I_ASST and mu"""
    f_r_min: float = 0.1
    """samples with |f_r| below this (N) are left out of theta, I_ASST and mu"""

    def check(self) -> None:
        require(self, ">=0", "f_h_min", "f_r_min")


# --------------------------------------------------------------------------------------------------------
# pHRC windows, online estimator: data/phrc_windows.py, controllers/dtrt.py
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PHRCWindowConfig(Checked):
    """Windows of pHRC recordings (DESIGN §4.2; `data/phrc_windows.py`). The paper does not give T_obs/T_fut
    for its pHRC experiment: 8 observed and 12 future samples at the recording's 100 Hz are our default.

    The split is by episode, separately for the free episodes (robot branch) and the avoid episodes (human
    branch): test first (depends only on the number of episodes of that case, the fraction and the seed),
    validation out of the rest, as `data.windows.split_trajectories`."""

    t_obs: int = 8
    t_fut: int = 12
    stride: int = 1
    """subsample the 100 Hz recording by this factor (1: windows at 100 Hz)"""
    test_fraction: float = 0.2
    val_fraction: float = 0.1
    split_seed: int = 0
    train_repeat: int = 32
    """each training episode appears this many times among the training sequences, so one epoch draws this
    many windows (at independent random starts) per episode: the trainer draws one window per sequence per
    epoch, which suits 90k short trajectories but not ~100 long episodes"""
    position_noise: float = 5e-5
    """std (m) of white noise added to the positions of each training copy (not to validation/test): an
    encoder/FK noise model, and what keeps a branch rolled forward on its own forecasts (the robot leading)
    from amplifying 100 Hz zig-zags -- the simulator's positions are noise-free, and a model trained on
    perfectly smooth histories reads a 0.1 mm zig-zag as a huge acceleration"""

    def window_config(self) -> WindowConfig:
        return WindowConfig(
            t_obs=self.t_obs,
            t_fut=self.t_fut,
            stride=self.stride,
            test_fraction=self.test_fraction,
            val_fraction=self.val_fraction,
            split_seed=self.split_seed,
        )

    def check(self) -> None:
        try:  # the fields shared with WindowConfig, named as this class's
            self.window_config().validate()
        except ConfigError as e:
            refuse(self, e.field, e.problem)
        require(self, ">=1", "train_repeat")
        require(self, ">=0", "position_noise")


# --------------------------------------------------------------------------------------------------------
# pHRC baselines: Cremer et al. 2020, Ma & Cheng 2024 (reconstructed) (DESIGN §5.3)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CremerConfig(Checked):
    """Cremer et al. (T-RO 2020) online intent estimator (DESIGN §5.3): RBF network adapted online."""

    n_axes: int = 3
    beta: float = 1.0
    """RBF width: sigma_i = exp(-beta |phi - c_i|^2), phi = [x, xd, f_h] in raw SI units"""
    centre_seed: int = 0
    """seed of the random +-1 centres and of the U(+-weight_init) initial weights"""
    alpha: float = 1.0
    """adaptation rate"""
    k: float = 0.01
    """sigma-modification (weight decay) gain, scaled by |s|"""
    g: float = 1.0
    """G = g I (V head, intended position/velocity)"""
    h: float = 0.1
    """H = h I (U head, human arm gains)"""
    weight_init: float = 0.01
    gain_min: float = 0.01
    gain_max: float = 50.0
    force_tau: float = 0.06
    """time constant of the force low-pass, s"""
    reach: float = 0.25
    """x_m = x + clip(x_d_hat - x, -reach, reach), m"""
    law: str = "lewis"
    """adaptation law: "design" = DESIGN §5.3 as written (the heads' updates scaled by diag(x_hat), diag(P_hat));
    "lewis" = the same law without those factors (Lewis' NN tuning law with sigma-modification). "design"
    is unstable in continuous time (the velocity columns grow like exp(|s| t) while s < 0) and diverges to
    NaN within seconds on guided episodes, so "lewis" is the default (see models/baselines/cremer.py)"""

    def check(self) -> None:
        require(self, "choice:design|lewis", "law")
        require(self, ">0", "n_axes", "beta", "alpha", "force_tau", "reach", "gain_min")
        require(self, ">=0", "k", "g", "h", "weight_init")
        if not self.gain_max > self.gain_min:
            refuse(self, "gain_max", f"must exceed gain_min {self.gain_min}, got {self.gain_max}")


@dataclasses.dataclass(frozen=True)
class MaChengConfig(Checked):
    """ "Ma & Cheng (reconstructed)" (DESIGN §5.3): MC-dropout Bayesian MLP over a 0.1 s window of
    [x, xd, f_h] predicting the next-step displacement with a predictive variance, confidence
    c = exp(-tr Sigma / sigma_c^2), full-time human guidance M xdd + D xd = f_h + c K_r (x_hat_{t+1} - x)."""

    window: int = 10
    """samples in the input window (0.1 s at 100 Hz)"""
    hidden: tuple[int, ...] = (128, 128)
    dropout: float = 0.1
    """dropout rate, active in training and in the MC samples at prediction time"""
    n_samples: int = 20
    """MC-dropout samples per prediction"""
    min_log_var: float = -12.0
    """floor of the aleatoric log-variance head (standardised units)"""
    sigma_c2: float = 0.0
    """sigma_c^2 in m^2; 0 = calibrated after training (median tr Sigma on validation guided windows / ln 2,
    so c = 1/2 there) and stored in the checkpoint"""
    mass: float = 10.0
    """admittance M, kg (the impedance baseline's)"""
    damping: float = 100.0
    """admittance D, N s/m"""
    k_r: float = 10_000.0
    """K_r, N/m; D/dt: with x_hat_{t+1} - x = v_hat dt the assistance is D v_hat (the model's predicted
    velocity, full weight at c = 1)"""

    def check(self) -> None:
        require(self, ">=1", "window", "hidden")
        require(self, "[0,1)", "dropout")
        if self.n_samples < 2:
            refuse(self, "n_samples", f"must be >= 2 (a variance needs two samples), got {self.n_samples}")
        require(self, ">=0", "sigma_c2", "damping", "k_r")
        require(self, ">0", "mass")


@dataclasses.dataclass(frozen=True)
class RuntimeConfig(Checked):
    """The online estimator (`controllers/dtrt.py`): both branches at ``dcgt.predictor_hz`` on a ring buffer of
    ``dcgt.control_hz`` samples, DCGT gains and the closed-loop admittance step every sample."""

    lookahead: int = 0
    """ticks past the current one at which the forecasts are evaluated for the reference (DESIGN §6: at the
    tick's own time, 0). The admittance step already carries the reference's local motion to t + dt, so 0
    is the neutral choice when the robot follows its own forecast; each extra tick makes the receding
    horizon run ahead of the forecast (the commanded speed grows by (lookahead + 2) / 2 per forecast)"""
    dcgt: DCGTConfig = DCGTConfig(velocity_gain=1000.0, velocity_fade=4.0)
    """the paper's DCGT with velocity tracking K_v = 1000 N s/m when the robot leads
    (``DCGTConfig.velocity_gain``: the forecasts set the reference's velocity, and the paper's K_d,r alone
    lets the commanded motion lag them), faded as (2(1 − κ))⁴ K_v (``DCGTConfig.velocity_fade``: gone once
    the human guides; picked by `experiments/phrc_ablation.py`'s declared rule). `runtime_preset` names the
    paper's law ("paper", K_v 0) and the linear fade ("linear_fade")"""

    def check(self) -> None:
        require(self, ">=0", "lookahead")


RUNTIME_PRESETS = ("shipped", "paper", "linear_fade")
"""named online-estimator configurations of `runtime_preset`"""


def runtime_preset(name: str, base: RuntimeConfig = RuntimeConfig()) -> RuntimeConfig:
    """``base`` or a named variant of the online estimator: "shipped" (``base`` as it is); "paper" (the
    paper's law: DCGT's game feedback alone, no velocity tracking, K_v = 0); "linear_fade" (K_v's linear fade
    2(1 − κ) K_v, p = 1: the online estimator before the fade exponent, `DCGTConfig.velocity_fade`)."""
    rep = dataclasses.replace
    if name == "shipped":
        return base
    if name == "paper":
        return rep(base, dcgt=rep(base.dcgt, velocity_gain=0.0, velocity_fade=1.0))
    if name == "linear_fade":
        return rep(base, dcgt=rep(base.dcgt, velocity_fade=1.0))
    raise ValueError(f"unknown runtime preset {name!r}; known: {list(RUNTIME_PRESETS)}")


@dataclasses.dataclass(frozen=True)
class TrainingSetConfig(Checked):
    """The pHRC training set (`phrc.record.record_training_set`, ``dtrt phrc record``), recorded with C MuJoCo
    physics under impedance control:

    - free episodes (robot branch): the fixed task at each nominal duration in ``free_durations``
      (``free_per_duration`` each, seeds 100 + j; the reference started ``start_lead`` of the path ahead,
      `sim.scene.lead_start`), then ``free_random`` partial tasks from random starts near the path
      (`sim.scene.free_start`, seed 200); all with random pushes up to ``push_max`` N (`sim.human.push_force`);
    - ``avoid`` human-guided avoid episodes of the fixed task (keys fold_in(key(seed), 100 + i));
    - ``free_random_late`` more partial tasks (seed 201), appended last.

    With ``dtrt`` (a checkpoint directory) the avoid episodes are recorded with DTRT under DCGT in the loop
    instead (closed-loop recordings; no free episodes)."""

    avoid: int = 300
    seed: int = 0
    free_durations: tuple[float, ...] = (8.0, 6.0, 10.0, 7.0, 9.0)
    free_per_duration: int = 12
    free_random: int = 60
    free_random_late: int = 120
    """more partial tasks from random starts (seed 201), appended after the avoid episodes (so the avoid
    episodes keep their indices, and every split of them, when these are added)"""
    start_lead: tuple[float, float] = (0.03, 0.15)
    """the fixed-task free episodes' reference starts U(lo, hi) of the path ahead, so the arm leaves the start
    at once instead of resting through the minimum-jerk path's slow first second (0 0: off, the recordings
    before the start fix; then the robot branch cannot tell at rest at the start whether to leave)"""
    push_max: float = 25.0
    batch: int = 100
    trim: float = 2.0
    """cut each episode this many seconds after it first reaches the goal (the robot branch sees it stop)"""
    dtrt: Path | None = None
    """record the avoid episodes with DTRT under DCGT (the runtime of this checkpoint directory) instead of
    impedance control"""
    runtime: RuntimeConfig = RuntimeConfig()
    sim: SimConfig = SimConfig()

    def check(self) -> None:
        require(self, ">=0", "avoid", "free_per_duration", "free_random", "free_random_late", "push_max")
        require(self, ">0", "free_durations")
        require(self, ">=1", "batch")
        require(self, ">=0", "start_lead")
        require(self, "ordered", "start_lead")
        if self.start_lead[1] >= 1.0:
            refuse(self, "start_lead", f"must be < 1 (a fraction of the path), got {self.start_lead}")


@dataclasses.dataclass(frozen=True)
class PHRCTrainConfig(Checked):
    """Training the pHRC estimators (`training/phrc.py`, ``dtrt phrc train``): DTRT's two branches and
    Franceschi's LSTM+FC on the same windows with the same budget (epochs x steps, batch, defaults)."""

    window: PHRCWindowConfig = PHRCWindowConfig()
    dtrt: DTRTConfig = DTRTConfig(
        branch=TransformerCVAEConfig(
            d_model=32, d_pos=8, d_ff=64, latent_dim=8, absolute_position=True, kl_anneal_steps=500
        )
    )
    """both branches (role set per branch); small for the 2-core CPU and the < 2 ms runtime budget"""
    lstm_fc: LSTMFCConfig = LSTMFCConfig()
    train: TrainConfig = TrainConfig(epochs=100, eval_every=300, warmup_steps=100)
    """the human branch and LSTM+FC share this budget (the Table II comparison)"""
    robot_position_noise: float = 3e-4
    """training position noise (m) of the robot branch instead of ``window.position_noise``: rolled forward
    on its own forecasts (the robot leading) it must follow where it is on the task rather than extrapolate
    its velocity, or rest becomes an unstable equilibrium (measured in the README: goal reached only with
    noise of this order)"""
    robot_epochs: int = 100

    def check(self) -> None:
        require(self, ">=0", "robot_position_noise")
        require(self, ">=1", "robot_epochs")
