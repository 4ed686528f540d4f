"""Distributions of Monte-Carlo dispersions, as small validated specs that draw from a NumPy generator.

A spec is a TOML table with ``dist`` and its parameters:

* ``{dist = "normal", mean = M, std = S}`` (optionally ``low``/``high`` to truncate by redrawing),
* ``{dist = "uniform", low = A, high = B}``,
* ``{dist = "log-uniform", low = A, high = B}`` (``A > 0``; uniform in ``log``),
* ``{dist = "choice", values = [...], weights = [...]}`` (weights optional),
* ``{dist = "fixed", value = V}``.

A bare number, string or list stands for ``fixed``. Drawing with ``size = 3`` gives three independent values
(MRP components, for instance). Parameters are strict finite numbers.

:meth:`support` lists the values a distribution's draws can reach at the extremes (both ends of an interval, every
choice; for the untruncated side of a normal, ``mean +- SUPPORT_SIGMAS std``: a draw beyond happens about once in
5e8), so a job checks its dispersions against each field's bounds before rendering anything.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import Field, model_validator

from marsopnav.renderer.config_schema import Strict

#: Standard deviations of an untruncated normal that :meth:`Normal.support` treats as its reach.
SUPPORT_SIGMAS = 6.0


class _Dist(Strict):
    def bounds(self) -> tuple[Optional[float], Optional[float]]:
        """The smallest and largest value a draw can take (``None``: unbounded on that side)."""
        pts = [float(x) for x in self.support()]
        return min(pts), max(pts)


class Normal(_Dist):
    dist: Literal["normal"]
    mean: float
    std: float = Field(ge=0.0)
    low: Optional[float] = None
    high: Optional[float] = None

    @model_validator(mode="after")
    def _bounds(self):
        if self.low is not None and self.high is not None and self.low >= self.high:
            raise ValueError(f"low = {self.low} must be below high = {self.high}")
        return self

    def draw(self, rng: np.random.Generator, size=None):
        x = rng.normal(self.mean, self.std, size)
        if self.low is None and self.high is None:
            return x
        lo = -np.inf if self.low is None else self.low
        hi = np.inf if self.high is None else self.high
        x = np.atleast_1d(x)
        for _ in range(1000):
            bad = (x < lo) | (x > hi)
            if not bad.any():
                break
            x[bad] = rng.normal(self.mean, self.std, int(bad.sum()))
        else:
            raise ValueError(f"normal({self.mean}, {self.std}) rarely falls in [{lo}, {hi}]")
        return x if size is not None else float(x[0])

    def bounds(self):
        return self.low, self.high

    def support(self) -> list:
        lo = (
            self.mean - SUPPORT_SIGMAS * self.std
            if self.low is None
            else max(self.low, self.mean - SUPPORT_SIGMAS * self.std)
        )
        hi = (
            self.mean + SUPPORT_SIGMAS * self.std
            if self.high is None
            else min(self.high, self.mean + SUPPORT_SIGMAS * self.std)
        )
        return [lo, self.mean, hi] if self.std > 0 else [self.mean]


class _Interval(_Dist):
    @model_validator(mode="after")
    def _order(self):
        if self.low > self.high:
            raise ValueError(f"low = {self.low} is above high = {self.high}")
        return self

    def support(self) -> list:
        return [self.low, self.high]


class Uniform(_Interval):
    dist: Literal["uniform"]
    low: float
    high: float

    def draw(self, rng, size=None):
        return rng.uniform(self.low, self.high, size)


class LogUniform(_Interval):
    dist: Literal["log-uniform"]
    low: float = Field(gt=0.0)
    high: float = Field(gt=0.0)

    def draw(self, rng, size=None):
        return np.exp(rng.uniform(np.log(self.low), np.log(self.high), size))


class Choice(_Dist):
    dist: Literal["choice"]
    values: list[Any] = Field(min_length=1)
    weights: Optional[list[float]] = None

    @model_validator(mode="after")
    def _weights(self):
        if self.weights is not None:
            if len(self.weights) != len(self.values):
                raise ValueError("weights must have one entry per value")
            if min(self.weights) < 0 or sum(self.weights) <= 0:
                raise ValueError("weights must be non-negative with a positive sum")
        return self

    def draw(self, rng, size=None):
        p = None if self.weights is None else np.asarray(self.weights) / np.sum(self.weights)
        idx = rng.choice(len(self.values), size=size, p=p)
        if size is None:
            return self.values[int(idx)]
        return [self.values[int(i)] for i in np.atleast_1d(idx)]

    def support(self) -> list:
        return list(self.values)


class Fixed(_Dist):
    dist: Literal["fixed"]
    value: Any

    def draw(self, rng, size=None):
        if size is None:
            return self.value
        if isinstance(self.value, list) and len(self.value) == int(np.prod(size)):
            return list(self.value)  # a fixed vector, e.g. an MRP
        return [self.value] * int(np.prod(size))

    def support(self) -> list:
        return [self.value]


Distribution = Annotated[Union[Normal, Uniform, LogUniform, Choice, Fixed], Field(discriminator="dist")]


def as_distribution_input(value: Any) -> Any:
    """Let a bare value stand for ``{dist = "fixed", value = ...}``."""
    if isinstance(value, dict):
        return value
    return {"dist": "fixed", "value": value}


def draw_value(dist, rng: np.random.Generator, size=None):
    """A plain Python value (or list) drawn from ``dist``: floats for numbers, as TOML would give them."""
    v = dist.draw(rng, size)
    if isinstance(v, np.ndarray):
        return [x.item() for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v
