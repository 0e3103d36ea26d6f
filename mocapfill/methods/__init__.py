"""The method registry and contract.

A method is a class registered by name. Its constructor only stores validated hyper-parameters;
`fit(Y, rng, context) -> Completion` completes `Y[N, T, D]` (NaN = missing). No method reads
files, prints, or touches global random state.

`context` (optional) says what the normalised numbers are: `Y * units_per_value + offset` is the
data in its own units, in mm for markers whatever the file's units (methods with physical
hyper-parameters, such as a weight scale in mm or distances between markers, need it) and `kind` is
"markers" (D = 3 x markers, XYZ each) or "channels".

A method fills every missing entry unless it cannot: then it leaves those entries NaN and says
why in `info["unfilled"]`, and the caller reports them; a NaN without a reason is an error.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
from typing import Any

import numpy as np

from ..errors import MethodError, UsageError

REGISTRY: dict[str, type["Method"]] = {}


@dataclasses.dataclass(frozen=True)
class FitContext:
    units_per_value: float = 1.0
    offset: np.ndarray | float = 0.0  # per-dimension mean removed by the normalisation
    kind: str = "markers"
    # frames of its recording each sequence stands for (None: equal): a held-out score weighs
    # each sequence's errors as the frames they will be mapped back to
    sequence_frames: np.ndarray | None = None
    # frames per second of each sequence as given (its recording's rate, times the resampling)
    sequence_rates: np.ndarray | None = None

    def to_data(self, Y: np.ndarray) -> np.ndarray:
        return Y * self.units_per_value + self.offset

    def from_data(self, X: np.ndarray) -> np.ndarray:
        return (X - self.offset) / self.units_per_value
    native_rate: bool = False  # True when Y holds whole trials at their own rate (repair of pmm/kalman)


@dataclasses.dataclass
class Completion:
    mean: np.ndarray                      # [N, T, D], observed entries included
    variance: np.ndarray | None = None    # [N, T, D] posterior variance, where the model has one
    trace: list[float] = dataclasses.field(default_factory=list)  # objective per iteration
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


class Method:
    """Base class: subclasses set `name`, `summary`, `version`, and implement `_fit`.

    Hyper-parameters are the keyword arguments of the subclass's `__init__` (with defaults);
    `params()` lists them, `from_params` builds one from `--param KEY=VALUE` strings.
    """

    name = ""
    summary = ""
    version = 1          # bump when results change, so stored benchmark cells are recomputed
    reference = ""
    single_trial = False  # works on one trial at its native rate: repair skips segmenting/resampling
    independent_sequences = False  # each sequence's fill depends on that sequence alone (in data units)
    has_variance = False  # returns Completion.variance (posterior variances of the fills)
    # working memory of a fit, in multiples of the float64 values it is given (a generous bound,
    # checked before a fit starts so that a huge trial fails with a message, not by the OOM killer)
    memory_factor = 40

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.name:
            REGISTRY[cls.name] = cls

    def fit(self, Y: np.ndarray, rng: np.random.Generator, context: FitContext | None = None) -> Completion:
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim != 3:
            raise MethodError(f"{self.name}: expected Y[N, T, D], got shape {Y.shape}")
        if not np.isfinite(Y[~np.isnan(Y)]).all():
            raise MethodError(f"{self.name}: Y holds inf values")
        if np.isnan(Y).all():
            raise MethodError(f"{self.name}: nothing is observed, so there is nothing to learn from")
        completion = self._fit(Y, rng, context or FitContext())
        observed = ~np.isnan(Y)
        mean = np.where(observed, Y, completion.mean)
        if np.isinf(mean).any() or (np.isnan(mean).any() and not completion.info.get("unfilled")):
            raise MethodError(f"{self.name}: produced non-finite values; try other hyper-parameters")
        completion.mean = mean
        if completion.variance is not None:
            completion.variance = np.where(observed, 0.0, np.maximum(completion.variance, 0.0))
        return completion

    def _fit(self, Y: np.ndarray, rng: np.random.Generator, context: FitContext) -> Completion:  # pragma: no cover
        raise NotImplementedError

    def fit_memory(self, values: list[np.ndarray]) -> int:
        """Bytes a fit of these trials' values ([frames, columns] each) may need at its peak:
        memory_factor times the values, unless the method knows better."""
        return int(self.memory_factor * sum(v.nbytes for v in values))

    def costly(self, values: list[np.ndarray]) -> bool:
        """Whether fitting these trials' values ([frames, columns] each, NaN where missing) takes
        long enough that `repair` runs the fill and its validation fit in two processes, whose
        start costs about 2 s: by default a joint method's fits do."""
        return not self.single_trial

    def for_validation(self) -> "Method":
        """The method as `repair --validate` fits it a second time, only to score the fills of
        hidden values: itself, unless it computes something besides its fills that the score
        never reads (lds: the checks that calibrate its sd). Its fills must be the same."""
        return self

    @classmethod
    def params(cls) -> dict[str, Any]:
        sig = inspect.signature(cls.__init__)
        return {k: p.default for k, p in sig.parameters.items() if k != "self"}

    def get_params(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.params()}

    @classmethod
    def from_params(cls, pairs: dict[str, str] | None = None) -> "Method":
        defaults = cls.params()
        kwargs = {}
        for key, text in (pairs or {}).items():
            if key not in defaults:
                raise UsageError(f"--param {key}: {cls.name} has no such parameter "
                                 f"(it has {', '.join(defaults) or 'none'})")
            kwargs[key] = parse_literal(key, text, defaults[key])
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{cls.name}: {exc}") from None


def parse_literal(key: str, text: str, default: Any) -> Any:
    """A `--param` value as a Python literal (never evaluated as code), coerced to the default's type."""
    if not isinstance(text, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text
    if isinstance(default, bool):
        if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off"):
            return value.lower() in ("true", "yes", "on")
        if not isinstance(value, bool):
            raise UsageError(f"--param {key}={text}: expected true or false")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise UsageError(f"--param {key}={text}: expected an integer")
        return value
    if isinstance(default, float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise UsageError(f"--param {key}={text}: expected a number")
        return float(value)
    return value


def positive(name: str, value, integer: bool = False):
    """Validation helper for constructors."""
    if integer and (not isinstance(value, (int, np.integer)) or isinstance(value, bool)):
        raise ValueError(f"{name} must be an integer, not {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be positive, not {value!r}")
    return int(value) if integer else float(value)


def get(name: str) -> type[Method]:
    if name not in REGISTRY:
        raise UsageError(f"unknown method {name!r}; `mocapfill methods` lists them: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name]


def names() -> list[str]:
    return list(REGISTRY)


def _load_all():
    from . import interpolation, lowrank, practitioners, lds, local, gpfactor, sparseloadings, autoregressive, tensor_gibbs  # noqa: F401,I001  (registration order = listing order)


_load_all()  # every method registered on import: methods.REGISTRY is complete from the start
