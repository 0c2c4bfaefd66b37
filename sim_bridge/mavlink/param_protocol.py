"""The MAVLink parameter protocol of the simulated vehicle (PARAM_*), PX4's ``_HASH_CHECK`` too.

The parameter set (``core.param_store.ParamStore``) holds the autopilot's and the navigator's
PX4 parameters plus a few read-only identity ones; an accepted PARAM_SET goes to the autopilot or
the navigator, and a value they refuse rolls back. Answers are returned, not sent: the vehicle
sends them to the requester or to everyone.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Final

from sim_bridge.core.navigator import Navigator
from sim_bridge.core.param_store import (
    HASH_PARAM,
    ParamStore,
    ParamType,
    decode_wire,
    encode_wire,
    hash_wire,
)
from sim_bridge.core.simulation import Simulation

__all__ = ["MESSAGES", "ParamProtocol"]

_LOG = logging.getLogger(__name__)

#: The messages :meth:`ParamProtocol.handle` takes.
MESSAGES: Final = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
#: Parameters served for information only (PARAM_SET answers with the unchanged value).
_READ_ONLY_PARAMS: Final = frozenset(
    {"MAV_SYS_ID", "MAV_COMP_ID", "SYS_AUTOSTART", "SIM_HOVER_THR"}
)
#: PX4 SITL's generic quadrotor airframe id (SYS_AUTOSTART).
_SITL_QUAD_AIRFRAME: Final = 10016
#: PARAM_VALUE.param_index of ``_HASH_CHECK`` (-1 on PX4's uint16 wire).
_HASH_INDEX: Final = 65535


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


class ParamProtocol:
    """PARAM_REQUEST_LIST / _READ / PARAM_SET against the vehicle's parameter set.

    ``mav`` is a pymavlink ``MAVLink`` used as a message factory; ``targets_me(sys, comp)``
    says whether a message is for this vehicle; ``drop(reason, detail)`` counts what is dropped.
    """

    def __init__(
        self,
        simulation: Simulation,
        navigator: Navigator,
        sysid: int,
        compid: int,
        mav: Any,
        targets_me: Callable[[int, int], bool],
        drop: Callable[[str, str], None],
    ) -> None:
        self._sim = simulation
        self._navigator = navigator
        self._mav = mav
        self._targets_me = targets_me
        self._drop = drop
        values: dict[str, float | int] = {}
        values.update(simulation.autopilot.params.as_dict())
        values.update(navigator.params.as_dict())
        values["MAV_SYS_ID"] = sysid
        values["MAV_COMP_ID"] = compid
        values["SYS_AUTOSTART"] = _SITL_QUAD_AIRFRAME
        values["SIM_HOVER_THR"] = float(simulation.autopilot.allocation.hover_thrust_norm)
        self.store = ParamStore(values, on_change=self._changed, read_only=_READ_ONLY_PARAMS)

    def _changed(self, name: str, value: float | int) -> None:
        # ConfigError if out of range: the store rolls the value back
        if name in self._navigator.params.as_dict():
            self._navigator.set_param(name, value)
        else:
            self._sim.autopilot.set_param(name, value)

    def hash_value(self) -> Any:
        """Return PARAM_VALUE of ``_HASH_CHECK``: the hash as uint32 bytes, index -1 (PX4)."""
        store = self.store
        return self._mav.param_value_encode(
            HASH_PARAM.encode("ascii"), hash_wire(store.hash_check()),
            int(ParamType.UINT32), store.count, _HASH_INDEX)

    def value(self, name: str) -> Any:
        """Return PARAM_VALUE of parameter ``name`` (PX4's bytewise encoding for INT32)."""
        store = self.store
        ptype = store.type_of(name)
        return self._mav.param_value_encode(
            name.encode("ascii"), encode_wire(store.get(name), ptype), int(ptype),
            store.count, store.index(name),
        )

    def handle(self, msg: Any) -> tuple[list[Any], list[Any]]:
        """Return (messages for the sender, messages for every peer) answering ``msg``."""
        mtype = msg.get_type()
        if not self._targets_me(msg.target_system, msg.target_component):
            self._drop("wrong_target", mtype)
            return [], []
        if mtype == "PARAM_REQUEST_LIST":
            # PX4 sends the cache hash first
            return [self.hash_value()] + [self.value(n) for n in self.store.names], []
        if mtype == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            name = self.store.name_at(index) if index >= 0 else _param_id(msg.param_id)
            if index < 0 and name == HASH_PARAM:
                return [self.hash_value()], []
            if name is None or name not in self.store:
                self._drop("unknown_param", str(name))
                return [], []
            return [self.value(name)], []
        name = _param_id(msg.param_id)  # PARAM_SET
        if name == HASH_PARAM:
            return [], []  # a ground station's "cache is current": PX4 answers nothing
        if name not in self.store:
            self._drop("unknown_param", name)
            return [], []
        ptype = self.store.type_of(name)
        sent_type = int(msg.param_type)
        wire_type = ParamType(sent_type) if sent_type in (6, 9) else ptype
        value = decode_wire(float(msg.param_value), wire_type)
        if not self.store.set(name, value):
            _LOG.info("PARAM_SET %s=%r refused", name, value)
        return [], [self.value(name)]  # PX4 answers with the value now in force
