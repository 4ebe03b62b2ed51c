"""The SDNN's network: a fully connected MLP 1 → [35, 20, 12, 10, 8] → 1 (tanh hidden,
linear output) on one flat parameter vector, with batched backprop for the per-sample
Jacobian (Levenberg–Marquardt) and the MSE gradient (scaled conjugate gradient)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from control_loop.plant import FloatArray
from vslam.errors import ControlError

__all__ = ["DEFAULT_LAYERS", "MLP"]

DEFAULT_LAYERS: tuple[int, ...] = (1, 35, 20, 12, 10, 8, 1)


class MLP:
    """Fully connected net, tanh hidden layers, linear output, parameters in one flat vector
    ``w`` ordered per layer as W (row-major, n_ℓ × n_ℓ₋₁) then b. Scalar input and output."""

    def __init__(self, layers: Sequence[int] = DEFAULT_LAYERS, seed: int = 0) -> None:
        layers = tuple(int(n) for n in layers)
        if len(layers) < 2 or layers[0] != 1 or layers[-1] != 1 or min(layers) < 1:
            raise ControlError(f"layers: expected (1, ..., 1) with sizes >= 1, got {layers}")
        self.layers = layers
        self._slices: list[tuple[slice, slice, tuple[int, int]]] = []
        off = 0
        for n_in, n_out in itertools.pairwise(layers):
            ws = slice(off, off + n_out * n_in)
            off += n_out * n_in
            bs = slice(off, off + n_out)
            off += n_out
            self._slices.append((ws, bs, (n_out, n_in)))
        self.n_params = off
        self.w = self.initial_weights(seed)

    def initial_weights(self, seed: int) -> FloatArray:
        """Nguyen–Widrow initialisation for the tanh layers (as MATLAB ``initnw``: weight rows
        of norm 0.7·n_ℓ^(1/n_ℓ₋₁), biases spread evenly so the units' active regions tile
        the [−1, 1] input range), uniform ±0.5 for the linear output layer (seeded)."""
        rng = np.random.default_rng(seed)
        w = np.empty(self.n_params)
        last = len(self._slices) - 1
        for li, (ws, bs, (n_out, n_in)) in enumerate(self._slices):
            if li == last:
                w[ws] = rng.uniform(-0.5, 0.5, n_out * n_in)
                w[bs] = rng.uniform(-0.5, 0.5, n_out)
                continue
            mag = 0.7 * n_out ** (1.0 / n_in)
            W = rng.uniform(-1.0, 1.0, (n_out, n_in))
            W *= mag / np.linalg.norm(W, axis=1, keepdims=True)
            b = mag * np.linspace(-1.0, 1.0, n_out) * np.sign(W[:, 0]) if n_out > 1 else np.zeros(1)
            w[ws] = W.ravel()
            w[bs] = b
        return w

    def layer_params(self, w: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
        """(W, b) per layer as views into the flat parameter vector ``w``."""
        return [(w[ws].reshape(shape), w[bs]) for ws, bs, shape in self._slices]

    def forward(self, x: ArrayLike, w: FloatArray | None = None) -> FloatArray:
        """Network output for scaled inputs ``x`` (any shape), same shape back."""
        x = np.asarray(x, dtype=np.float64)
        a = x.reshape(-1, 1)
        params = self.layer_params(self.w if w is None else w)
        for W, b in params[:-1]:
            a = np.tanh(a @ W.T + b)
        W, b = params[-1]
        return (a @ W.T + b).reshape(x.shape)

    def _activations(self, x: FloatArray, w: FloatArray) -> list[FloatArray]:
        acts = [x.reshape(-1, 1)]
        params = self.layer_params(w)
        for W, b in params[:-1]:
            acts.append(np.tanh(acts[-1] @ W.T + b))
        W, b = params[-1]
        acts.append(acts[-1] @ W.T + b)
        return acts

    def jacobian(
        self, x: ArrayLike, w: FloatArray | None = None, out: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Per-sample gradients of the output w.r.t. ``w`` by batched backprop:
        returns (y (B,), J (B, n_params)); ``out`` may supply J's buffer (any float dtype)."""
        w = self.w if w is None else w
        x = np.asarray(x, dtype=np.float64).ravel()
        acts = self._activations(x, w)
        B = x.size
        J = np.empty((B, self.n_params)) if out is None else out[:B]
        params = self.layer_params(w)
        delta = np.ones((B, 1))
        for li in range(len(params) - 1, -1, -1):
            ws, bs, (n_out, n_in) = self._slices[li]
            a_prev = acts[li]
            J[:, ws] = (delta[:, :, None] * a_prev[:, None, :]).reshape(B, n_out * n_in)
            J[:, bs] = delta
            if li > 0:
                delta = (delta @ params[li][0]) * (1.0 - a_prev**2)
        return acts[-1].ravel(), J

    def gradient(
        self,
        x: ArrayLike,
        t: ArrayLike,
        w: FloatArray | None = None,
    ) -> tuple[float, FloatArray]:
        """(MSE, ∇MSE) on scaled data by backprop without forming J (for SCG)."""
        w = self.w if w is None else w
        x = np.asarray(x, dtype=np.float64).ravel()
        t = np.asarray(t, dtype=np.float64).ravel()
        acts = self._activations(x, w)
        P = x.size
        err = acts[-1].ravel() - t
        g = np.empty(self.n_params)
        params = self.layer_params(w)
        delta = (2.0 / P) * err[:, None]
        for li in range(len(params) - 1, -1, -1):
            ws, bs, _ = self._slices[li]
            a_prev = acts[li]
            g[ws] = (delta.T @ a_prev).ravel()
            g[bs] = delta.sum(axis=0)
            if li > 0:
                delta = (delta @ params[li][0]) * (1.0 - a_prev**2)
        return float(np.mean(err**2)), g

    def mse(self, x: ArrayLike, t: ArrayLike, w: FloatArray | None = None) -> float:
        """Mean squared error on (scaled) data."""
        return float(np.mean((self.forward(x, w) - np.asarray(t, dtype=np.float64)) ** 2))
