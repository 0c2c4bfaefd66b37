"""The input z(x, u) of the artificial system's feature map Φ, with its analytic Jacobian.

``features='quadrotor'`` (the 12-state of ``layout.py``): absolute position is left out because
the dynamics are translation invariant, which is what lets a model learnt on one part of a helix
predict the next part; angles enter as (sin, cos); with the ``attitude`` interface the yaw
set-point enters as (sin, cos) of its error to the yaw (what the attitude loop acts on). With
``thrust_features``, u_thrust · R(Θ)e_3 (3): eq. (1)'s thrust direction times the thrust command.
The paper's ``state`` target needs position in the input (the next position depends on it), so
then the position is prepended. ``features='raw'`` uses z = [S, U] unchanged (the paper's T_k).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.algorithm.layout import EULER, EULER_RATES, NU, NX, U_THRUST, VEL, YAW, Interface
from pmpc_offboard.errors import ConfigError

FloatArray = NDArray[np.float64]


class FeatureMap:
    """z = g(x, u) fed to the network (module docstring), with dz/d[x, u] analytic.

    Order of z: the copied components (position if asked, velocity, Euler rates, inputs), then
    sin and cos of the Euler angles, then sin and cos of (yaw_sp − yaw) for the attitude
    interface, then u_thrust · R(Θ)e_3 when ``thrust_features``.
    """

    def __init__(
        self,
        kind: str,
        nx: int,
        nu: int,
        interface: Interface,
        with_position: bool,
        thrust_features: bool = False,
    ) -> None:
        if kind == "quadrotor" and (nx != NX or nu != NU):
            raise ConfigError(
                f"LearnerConfig.features='quadrotor' needs nx={NX}, nu={NU}; got nx={nx}, nu={nu}"
            )
        self.kind = kind
        self.nx, self.nu = nx, nu
        nxu = nx + nu
        self._angles = kind == "quadrotor"
        self._yaw_err = kind == "quadrotor" and interface == Interface.ATTITUDE
        self._thrust = kind == "quadrotor" and thrust_features
        if kind == "raw":
            ident = list(range(nxu))
        else:
            ident = [*(range(3) if with_position else ()), *range(VEL.start, VEL.stop)]
            ident += list(range(EULER_RATES.start, EULER_RATES.stop))
            ident += [nx + j for j in range(nu - 1 if self._yaw_err else nu)]
        self._ident = np.array(ident, dtype=int)
        n_id = len(ident)
        self.n = n_id + (6 if self._angles else 0) + (2 if self._yaw_err else 0)
        self.n += 3 if self._thrust else 0
        g0 = np.zeros((self.n, nxu))
        g0[np.arange(n_id), self._ident] = 1.0
        self._g0_flat = g0.ravel()
        # flat indices into g (n, nxu) of the entries that depend on (x, u), in the order
        # ``_varying_values`` produces them
        idx: list[int] = []
        r = n_id
        if self._angles:
            idx += [(r + k) * nxu + EULER.start + k for k in range(3)]  # d sin / d angle
            idx += [(r + 3 + k) * nxu + EULER.start + k for k in range(3)]  # d cos / d angle
            r += 6
        if self._yaw_err:
            up, ym = nx + 3, YAW
            idx += [r * nxu + up, r * nxu + ym, (r + 1) * nxu + up, (r + 1) * nxu + ym]
            r += 2
        if self._thrust:
            idx += [(r + k) * nxu + nx + U_THRUST for k in range(3)]
            idx += [(r + k) * nxu + EULER.start + j for k in range(3) for j in range(3)]
        self._var_idx = np.array(idx, dtype=int)

    def __call__(self, xu: FloatArray) -> FloatArray:
        """Return z (B, n) for stacked [x, u] rows ``xu`` (B, nx + nu)."""
        return self._eval(xu, jacobian=False)[0]

    def jacobian(self, xu: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (z (B, n), dz/d[x, u] (B, n, nx + nu))."""
        z, vals = self._eval(xu, jacobian=True)
        g = np.tile(self._g0_flat, (xu.shape[0], 1))
        if self._var_idx.size:
            g[:, self._var_idx] = vals
        return z, g.reshape(xu.shape[0], self.n, self.nx + self.nu)

    def _eval(self, xu: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray]:
        parts = [xu[:, self._ident]]
        dvals: list[FloatArray] = []
        if self._angles:
            ang = xu[:, EULER]
            s, c = np.sin(ang), np.cos(ang)
            parts += [s, c]
            dvals += [c, -s]
        if self._yaw_err:
            e = xu[:, self.nx + 3 : self.nx + 4] - xu[:, YAW : YAW + 1]
            se, ce = np.sin(e), np.cos(e)
            parts += [se, ce]
            dvals += [ce, -ce, -se, se]
        if self._thrust:
            ut = xu[:, self.nx + U_THRUST, None]
            b3, db3 = _body_z_axis(xu[:, EULER], with_jacobian=jacobian)
            parts.append(ut * b3)
            if jacobian:
                dvals += [b3, ut * db3.reshape(-1, 9)]
        z = np.concatenate(parts, axis=1)
        if not jacobian or not dvals:
            return z, np.empty((xu.shape[0], 0))
        return z, np.concatenate(dvals, axis=1)


def _body_z_axis(euler: FloatArray, with_jacobian: bool) -> tuple[FloatArray, FloatArray]:
    """Return R(Θ)e_3 (B, 3), the FRD body z axis in NED (eq. 1's thrust direction).

    With ``with_jacobian`` also its Jacobian w.r.t. (φ, θ, ψ), shape (B, 3, 3) (else empty).
    """
    cs, sn = np.cos(euler), np.sin(euler)
    cf, ct, cp = cs[:, 0], cs[:, 1], cs[:, 2]
    sf, st, sp = sn[:, 0], sn[:, 1], sn[:, 2]
    cf_st = cf * st
    b3 = np.stack([cf_st * cp + sf * sp, cf_st * sp - sf * cp, cf * ct], axis=1)
    if not with_jacobian:
        return b3, np.empty(0)
    sf_st = sf * st
    jac = np.empty((euler.shape[0], 3, 3))
    jac[:, 0, 0] = -sf_st * cp + cf * sp
    jac[:, 1, 0] = -sf_st * sp - cf * cp
    jac[:, 2, 0] = -sf * ct
    jac[:, 0, 1] = cf * ct * cp
    jac[:, 1, 1] = cf * ct * sp
    jac[:, 2, 1] = -cf_st
    jac[:, 0, 2] = -b3[:, 1]
    jac[:, 1, 2] = b3[:, 0]
    jac[:, 2, 2] = 0.0
    return b3, jac
