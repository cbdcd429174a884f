"""Unified central projection model (UCM) of one fisheye lens (paper Sec. II-B, eqs. 3-5, 15).

Pixel convention: pixel centres at integer coordinates, (0, 0) is the centre of the top-left
pixel, u grows along columns and v along rows (as OpenCV and ViSP). An image is indexed
``img[v, u]``.

Lens frame: z along the optical axis, x along +u, y along +v.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Default border (px) removed from the validity mask: half the 7-tap derivative filter, so that
#: the gradients of every kept pixel are computed from pixels inside the image.
DEFAULT_BORDER_PX = 3


@dataclass(frozen=True)
class UnifiedCamera:
    """One UCM lens: intrinsics k = {au, av, u0, v0, xi} (eq. 5), image size and field of view.

    Args:
        au, av: generalised scale factors alpha_u, alpha_v (px).
        u0, v0: principal point (px, pixel-centre convention).
        xi: distance between the sphere centre and the second projection centre (eq. 4).
        width, height: image size (px).
        fov_deg: full field of view (deg) used by the validity mask; 191 for the ONE X2.
    """

    au: float
    av: float
    u0: float
    v0: float
    xi: float
    width: int
    height: int
    fov_deg: float = 191.0
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    # --- model -----------------------------------------------------------------------------

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix of eq. 5."""
        return np.array([[self.au, 0.0, self.u0], [0.0, self.av, self.v0], [0.0, 0.0, 1.0]])

    @property
    def min_zs(self) -> float:
        """Rays with Z_s <= min_zs cannot be projected: there the UCM is not injective
        (xi > 1: 1 + xi*Z_s <= 0) or the denominator Z_s + xi vanishes (xi <= 1)."""
        xi = self.xi
        return -min(xi, 1.0 / xi) if xi > 0 else 0.0

    def sphere_to_normalized(self, Xs: np.ndarray) -> np.ndarray:
        """Eq. 4: unit-sphere points (N, 3) -> normalised coordinates x (N, 2), NaN if invalid."""
        Xs = np.asarray(Xs, dtype=float)
        zs = Xs[:, 2]
        ok = zs > self.min_zs
        d = np.where(ok, zs + self.xi, np.nan)
        return Xs[:, :2] / d[:, None]

    def project(self, points: np.ndarray) -> np.ndarray:
        """Eqs. 3-5: (N, 3) points in the lens frame -> (N, 2) float pixels (u, v).

        NaN where a point cannot be projected (at the centre, or Z_s <= min_zs). Points outside
        the field of view but inside the model's domain are projected (use :meth:`in_fov`).
        """
        X = np.atleast_2d(np.asarray(points, dtype=float))
        rho = np.linalg.norm(X, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            Xs = X / np.where(rho > 0, rho, np.nan)[:, None]
        x = self.sphere_to_normalized(Xs)
        return np.stack([self.au * x[:, 0] + self.u0, self.av * x[:, 1] + self.v0], axis=1)

    def pixel_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Inverse of eq. 5: pixels (N, 2) -> normalised coordinates (N, 2)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        return np.stack([(uv[:, 0] - self.u0) / self.au, (uv[:, 1] - self.v0) / self.av], axis=1)

    def normalized_to_sphere(self, x: np.ndarray) -> np.ndarray:
        """Inverse of eq. 4 on the principal branch: (N, 2) -> unit vectors X_S (N, 3), NaN
        where no ray of the model's domain maps to x."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        r2 = np.sum(x * x, axis=1)
        xi = self.xi
        disc = 1.0 + (1.0 - xi * xi) * r2
        with np.errstate(invalid="ignore"):
            eta = (xi + np.sqrt(np.where(disc >= 0, disc, np.nan))) / (1.0 + r2)
        Xs = np.stack([eta * x[:, 0], eta * x[:, 1], eta - xi], axis=1)
        Xs[~(Xs[:, 2] > self.min_zs)] = np.nan
        return Xs

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit vectors on the sphere (X_S of eq. 3), NaN if invalid."""
        return self.normalized_to_sphere(self.pixel_to_normalized(uv))

    def in_fov(self, Xs: np.ndarray) -> np.ndarray:
        """True for directions (N, 3) within half the field of view of the optical axis."""
        Xs = np.atleast_2d(np.asarray(Xs, dtype=float))
        n = np.linalg.norm(Xs, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return Xs[:, 2] / n >= np.cos(np.radians(self.fov_deg / 2.0))

    def fov_radius_px(self) -> tuple[float, float]:
        """Image-circle semi-axes (px along u, along v) of the field of view:
        r = alpha * sin(theta) / (cos(theta) + xi) at theta = fov/2."""
        th = np.radians(self.fov_deg / 2.0)
        r = np.sin(th) / (np.cos(th) + self.xi)
        return self.au * r, self.av * r

    # --- interaction matrix ---------------------------------------------------------------

    def point_interaction_matrix(self, x: np.ndarray, rho) -> np.ndarray:
        """Eq. 15: L_x (N, 2, 6), with d(x)/dt = L_x @ v_lens for a static point at range rho.

        gamma = sqrt(1 + (1 - xi^2)(x^2 + y^2)) (the paper prints 1 + xi^2: a typo; PhOVS and the
        finite-difference test use 1 - xi^2). At xi = 0 this is the classic perspective L_x.

        Args:
            x: (N, 2) normalised coordinates.
            rho: range (m) of each point: a scalar or (N,) array.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return np.stack(point_interaction_rows(x[:, 0], x[:, 1], self.xi, rho), axis=1)

    # --- image ------------------------------------------------------------------------------

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) arrays u and v of every pixel centre."""
        return np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))

    def mask(self, border: int = DEFAULT_BORDER_PX) -> np.ndarray:
        """Validity mask (H, W) bool: pixels whose ray lies inside the field-of-view circle and that
        are at least ``border`` px from the image edge and from the circle.

        The default border (3 px) is half the 7-tap derivative filter, so every kept pixel has its
        gradient computed from valid pixels (real images are black outside the circle).
        """
        key = ("mask", int(border))
        if key not in self._cache:
            u, v = self.pixel_grid()
            ru, rv = self.fov_radius_px()
            # Elliptic distance to the circle, in px along the smaller semi-axis.
            dn = np.sqrt(((u - self.u0) / ru) ** 2 + ((v - self.v0) / rv) ** 2)
            inside = dn * min(ru, rv) <= min(ru, rv) - border
            Xs = self.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
            ok = np.isfinite(Xs[:, 0]).reshape(u.shape) & inside
            b = int(border)
            edge = np.zeros_like(ok)
            edge[b : self.height - b, b : self.width - b] = True
            m = ok & edge
            m.setflags(write=False)
            self._cache[key] = m
        return self._cache[key]

    def scaled(self, width: int) -> "UnifiedCamera":
        """The same lens at another resolution: au, av, u0, v0 scale with s = width / self.width
        (u0' = (u0 + 0.5) s - 0.5, pixel-centre convention); xi and the field of view stay."""
        if not (isinstance(width, (int, np.integer)) and width > 0):
            raise ValueError(f"width must be a positive integer, got {width!r}")
        s = width / self.width
        height = int(round(self.height * s))
        return UnifiedCamera(
            au=self.au * s,
            av=self.av * s,
            u0=(self.u0 + 0.5) * s - 0.5,
            v0=(self.v0 + 0.5) * s - 0.5,
            xi=self.xi,
            width=int(width),
            height=height,
            fov_deg=self.fov_deg,
        )


def point_interaction_rows(x, y, xi, rho) -> tuple[np.ndarray, np.ndarray]:
    """The two rows of eq. 15 as (N, 6) arrays (x row, y row); see
    :meth:`UnifiedCamera.point_interaction_matrix`."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    rho = np.broadcast_to(np.asarray(rho, dtype=float), x.shape)
    g = np.sqrt(1.0 + (1.0 - xi * xi) * (x * x + y * y))
    gx = g + xi
    xy = x * y
    Lx = np.stack(
        [
            -(1.0 + x * x * (1.0 - xi * gx) + y * y) / (rho * gx),
            xi * xy / rho,
            g * x / rho,
            xy,
            -((1.0 + x * x) * g - xi * y * y) / gx,
            y,
        ],
        axis=-1,
    )
    Ly = np.stack(
        [
            xi * xy / rho,
            -(1.0 + y * y * (1.0 - xi * gx) + x * x) / (rho * gx),
            g * y / rho,
            ((1.0 + y * y) * g - xi * x * x) / gx,
            -xy,
            -x,
        ],
        axis=-1,
    )
    return Lx, Ly
