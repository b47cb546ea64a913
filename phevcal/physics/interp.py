"""Fast interpolation on uniform grids (the plant calls these every step: no scipy, no pandas).

Maps are stored on their source grids (ADVISOR's, scaled); :func:`resample_uniform` puts them once
onto a fine uniform grid so that a lookup is a few array operations. Outside the grid the value is
held at the edge (callers check limits separately).
"""

from __future__ import annotations

import numpy as np


def bilinear_nonuniform(xs, ys, z, x, y):
    """Bilinear interpolation on a (possibly non-uniform) rectilinear grid, edges held."""
    xs, ys, z = np.asarray(xs, float), np.asarray(ys, float), np.asarray(z, float)
    x = np.clip(np.asarray(x, float), xs[0], xs[-1])
    y = np.clip(np.asarray(y, float), ys[0], ys[-1])
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, xs.size - 2)
    j = np.clip(np.searchsorted(ys, y, side="right") - 1, 0, ys.size - 2)
    fx = (x - xs[i]) / (xs[i + 1] - xs[i])
    fy = (y - ys[j]) / (ys[j + 1] - ys[j])
    return ((1 - fx) * (1 - fy) * z[i, j] + fx * (1 - fy) * z[i + 1, j]
            + (1 - fx) * fy * z[i, j + 1] + fx * fy * z[i + 1, j + 1])


class UniformGrid2D:
    """z(x, y) on a uniform grid; ``__call__`` is bilinear with edges held."""

    __slots__ = ("x0", "y0", "dx", "dy", "nx", "ny", "z", "_zf", "_ix", "_iy")

    def __init__(self, x0: float, dx: float, nx: int, y0: float, dy: float, ny: int, z: np.ndarray):
        self.x0, self.dx, self.nx = float(x0), float(dx), int(nx)
        self.y0, self.dy, self.ny = float(y0), float(dy), int(ny)
        self.z = np.ascontiguousarray(z, dtype=float)
        assert self.z.shape == (self.nx, self.ny)
        self._zf = self.z.ravel()
        self._ix, self._iy = 1.0 / self.dx, 1.0 / self.dy

    @classmethod
    def resample(cls, xs, ys, z, dx: float, dy: float) -> "UniformGrid2D":
        xs, ys = np.asarray(xs, float), np.asarray(ys, float)
        nx = int(round((xs[-1] - xs[0]) / dx)) + 1
        ny = int(round((ys[-1] - ys[0]) / dy)) + 1
        gx = xs[0] + np.arange(nx) * dx
        gy = ys[0] + np.arange(ny) * dy
        X, Y = np.meshgrid(gx, gy, indexing="ij")
        return cls(xs[0], dx, nx, ys[0], dy, ny, bilinear_nonuniform(xs, ys, z, X, Y))

    @property
    def x_axis(self):
        return self.x0 + np.arange(self.nx) * self.dx

    @property
    def y_axis(self):
        return self.y0 + np.arange(self.ny) * self.dy

    def __call__(self, x, y):
        u = (np.asarray(x, float) - self.x0) * self._ix
        v = (np.asarray(y, float) - self.y0) * self._iy
        u = np.minimum(np.maximum(u, 0.0), self.nx - 1.0)
        v = np.minimum(np.maximum(v, 0.0), self.ny - 1.0)
        i = np.minimum(u.astype(np.intp), self.nx - 2)
        j = np.minimum(v.astype(np.intp), self.ny - 2)
        fx = u - i
        fy = v - j
        k = i * self.ny + j
        zf = self._zf
        z00 = zf[k]
        z01 = zf[k + 1]
        z10 = zf[k + self.ny]
        z11 = zf[k + self.ny + 1]
        a = z00 + fy * (z01 - z00)
        b = z10 + fy * (z11 - z10)
        return a + fx * (b - a)


class UniformGrid1D:
    """y(x) on a uniform grid, linear, edges held."""

    __slots__ = ("x0", "dx", "n", "y", "_ix", "_xs")

    def __init__(self, x0: float, dx: float, y: np.ndarray):
        self.x0, self.dx = float(x0), float(dx)
        self.y = np.ascontiguousarray(y, dtype=float)
        self.n = self.y.size
        self._ix = 1.0 / self.dx
        self._xs = self.x0 + np.arange(self.n) * self.dx

    @classmethod
    def resample(cls, xs, ys, dx: float) -> "UniformGrid1D":
        xs = np.asarray(xs, float)
        n = int(round((xs[-1] - xs[0]) / dx)) + 1
        g = xs[0] + np.arange(n) * dx
        return cls(xs[0], dx, np.interp(g, xs, ys))

    @property
    def x_axis(self):
        return self.x0 + np.arange(self.n) * self.dx

    def __call__(self, x):
        # np.interp is one C call (binary search) and holds the edge values, as wanted
        return np.interp(x, self._xs, self.y)
