"""Experience pool: FIFO of the latest 𝒩 transitions (S_{k-1}, U_{k-1}, S_k).

Paper Sec. 3.4 and Alg. 3 steps 7–12: while the pool holds fewer than 𝒩 pairs each new pair
is appended; once full, the oldest pair is removed and the newest stored, so the data set Ω_k of
eq. (7) always holds the latest 𝒩 transitions; the artificial system trains on it (Alg. 3 step 13).

Storage is a preallocated ring buffer: ``add`` is O(1) and allocation-free; ``snapshot`` copies the
contents, oldest first, into contiguous arrays that the learner may keep while the pool moves on.
Every accepted transition gets a sequence number (0, 1, 2, …); a snapshot carries the number of its
oldest row so an incremental learner (RLS) can tell which rows it has not seen yet.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.algorithm.layout import NU, NX
from pmpc_offboard.errors import ConfigError, InputError

FloatArray = NDArray[np.float64]

_log = logging.getLogger(__name__)

#: Reasons a transition is rejected (keys of ``ExperiencePool.rejected``).
REJECT_REASONS = ("non_finite", "ground_contact")


@dataclass(frozen=True)
class PoolSnapshot:
    """Contiguous copy of the pool, oldest transition first (eq. 7's Ω_k).

    Row i is the transition (s[i], u[i]) -> s_next[i] with sequence number ``first_seq + i``.
    """

    #: [state units, layout.py] S_{k-1}, shape (n, nx)
    s: FloatArray
    #: [input units, per interface] U_{k-1}, shape (n, nu)
    u: FloatArray
    #: [state units] S_k, shape (n, nx)
    s_next: FloatArray
    #: sequence number of row 0 (number of transitions accepted before it)
    first_seq: int = 0

    def __post_init__(self) -> None:
        s, u, s_next = (np.asarray(a, dtype=float) for a in (self.s, self.u, self.s_next))
        if s.ndim != 2 or u.ndim != 2 or s_next.shape != s.shape or u.shape[0] != s.shape[0]:
            raise InputError(
                f"PoolSnapshot: inconsistent shapes s={s.shape}, u={u.shape}, s_next={s_next.shape}"
            )
        if self.first_seq < 0:
            raise InputError(f"PoolSnapshot.first_seq must be >= 0, got {self.first_seq}")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "s_next", s_next)

    def __len__(self) -> int:
        return int(self.s.shape[0])

    @property
    def end_seq(self) -> int:
        """Return the sequence number one past the newest row."""
        return self.first_seq + len(self)

    @classmethod
    def from_arrays(
        cls, s: ArrayLike, u: ArrayLike, s_next: ArrayLike, first_seq: int = 0
    ) -> PoolSnapshot:
        """Return a snapshot of given arrays (copied), e.g. transitions read from a log."""
        return cls(
            np.array(s, dtype=float, ndmin=2),
            np.array(u, dtype=float, ndmin=2),
            np.array(s_next, dtype=float, ndmin=2),
            first_seq,
        )

    @classmethod
    def from_sequence(cls, states: ArrayLike, inputs: ArrayLike) -> PoolSnapshot:
        """Return the transitions of a trajectory: states (T+1, nx) under inputs (T, nu)."""
        x = np.asarray(states, dtype=float)
        u = np.asarray(inputs, dtype=float)
        if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0] + 1:
            raise InputError(
                f"from_sequence: need states (T+1, nx) and inputs (T, nu), got {x.shape}, {u.shape}"
            )
        return cls(x[:-1].copy(), u.copy(), x[1:].copy())


class ExperiencePool:
    """FIFO of the latest ``capacity`` transitions (paper's 𝒩; eq. 7, Alg. 3 steps 7–12).

    Non-finite transitions are rejected and counted (``rejected['non_finite']``), never stored:
    one NaN in the pool would poison every later fit. Transitions the caller marks as touching
    the ground (``add(..., ground_contact=True)``) are rejected and counted
    (``rejected['ground_contact']``): a vehicle resting on or striking the ground is not flying,
    and a learner that fits it learns the ground as dynamics (measured: it then held a crashed
    vehicle on the ground). Wrong shapes are a caller bug and raise ``InputError``.
    """

    def __init__(self, capacity: int, nx: int = NX, nu: int = NU) -> None:
        for name, value in (("capacity", capacity), ("nx", nx), ("nu", nu)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
                raise ConfigError(
                    f"ExperiencePool.{name} must be a positive integer, got {value!r}"
                )
        self._capacity = int(capacity)
        self._nx = int(nx)
        self._nu = int(nu)
        self._s = np.empty((self._capacity, self._nx))
        self._u = np.empty((self._capacity, self._nu))
        self._s_next = np.empty((self._capacity, self._nx))
        self._head = 0  # index where the next transition is written
        self._size = 0
        self._accepted = 0
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)

    @property
    def capacity(self) -> int:
        """Return 𝒩, the maximum number of transitions held."""
        return self._capacity

    @property
    def nx(self) -> int:
        """Return the state dimension."""
        return self._nx

    @property
    def nu(self) -> int:
        """Return the input dimension."""
        return self._nu

    @property
    def accepted(self) -> int:
        """Return the number of transitions accepted since construction (or ``clear``)."""
        return self._accepted

    @property
    def rejected(self) -> Mapping[str, int]:
        """Return a read-only view of the rejection counts by reason."""
        return MappingProxyType(self._rejected)

    @property
    def full(self) -> bool:
        """Return True once the pool holds 𝒩 transitions (Alg. 3 step 9)."""
        return self._size == self._capacity

    def __len__(self) -> int:
        return self._size

    def add(
        self, s_prev: ArrayLike, u_prev: ArrayLike, s: ArrayLike, ground_contact: bool = False
    ) -> bool:
        """Store the transition (S_{k-1}, U_{k-1}) -> S_k; return False if rejected (Alg. 3 8–11).

        When the pool is full the oldest transition is overwritten (Alg. 3 steps 10–11).
        ``ground_contact``: the caller knows the vehicle touched the ground during it (never
        stored, counted).
        """
        sp = np.asarray(s_prev, dtype=float)
        up = np.asarray(u_prev, dtype=float)
        sn = np.asarray(s, dtype=float)
        if sp.shape != (self._nx,) or up.shape != (self._nu,) or sn.shape != (self._nx,):
            raise InputError(
                f"ExperiencePool.add: expected s_prev ({self._nx},), u_prev ({self._nu},), "
                f"s ({self._nx},); got {sp.shape}, {up.shape}, {sn.shape}"
            )
        if ground_contact:
            self._rejected["ground_contact"] += 1
            _log.debug("experience pool: rejected a transition touching the ground")
            return False
        if not (np.isfinite(sp).all() and np.isfinite(up).all() and np.isfinite(sn).all()):
            self._rejected["non_finite"] += 1
            _log.debug("experience pool: rejected a non-finite transition")
            return False
        i = self._head
        self._s[i] = sp
        self._u[i] = up
        self._s_next[i] = sn
        self._head = (i + 1) % self._capacity
        self._size = min(self._size + 1, self._capacity)
        self._accepted += 1
        return True

    def snapshot(self) -> PoolSnapshot:
        """Return a contiguous copy of the pool, oldest transition first."""
        n = self._size
        start = (self._head - n) % self._capacity
        idx = (start + np.arange(n)) % self._capacity
        return PoolSnapshot(
            self._s[idx], self._u[idx], self._s_next[idx], first_seq=self._accepted - n
        )

    def forget(self) -> None:
        """Drop every transition; keep the counters and the sequence numbering.

        For a dynamics change: the older transitions describe the vehicle as it was, but what
        was accepted and rejected still happened, and an incremental learner must see the next
        transitions as new (their sequence numbers continue).
        """
        self._head = 0
        self._size = 0

    def clear(self) -> None:
        """Drop every transition and reset the counters."""
        self._head = 0
        self._size = 0
        self._accepted = 0
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)
