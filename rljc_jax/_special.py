"""Student's t tail of the split search's t-test, in float32: ``I_x(df / 2, 1 / 2)``.

``jax.scipy.special.betainc`` evaluates the same continued fraction (DLMF 8.17.22, modified
Lentz), but for this use it has two faults in float32 (measured 2026-12-18 against scipy):

- **It always runs its 200-step cap.** It stops only when every element's step rounds to
  exactly 1 (a threshold of half an ulp), and float32 rounding keeps some element off 1. At
  2,048 segments that loop took 0.78 ms of the 1.3 ms that the split search spends outside
  the BIT passes (synthetic 10k). Here each element stops once its step is within one ulp of
  1, and the loop ends when all have (20-22 steps in the benchmark datasets' fits).
- **It loses the p-value of large segments.** Given only ``x = df / (df + t2)``, it takes
  ``1 - x`` and ``log x`` from a float32 ``x`` near 1, and ``log B(a, b)`` as a difference of
  large ``lgamma``s: at ``df = 1e4`` to ``2e6`` its p-values were off by up to 26x, 601 of
  300,000 of them negative (a negative p passes any gate). Here both ``x`` and ``1 - x`` and
  their logarithms come from ``r = t2 / df`` (``log x = -log1p(r)``), and ``log B`` from
  ``jax.scipy.special.betaln``.
"""

import jax
import jax.numpy as jnp
from jax.scipy.special import betaln

MAX_STEPS = 200  # jax's float32 cap
_EPS = float(jnp.finfo(jnp.float32).eps)


def quotients(*pairs):
    """``tuple(num / den for num, den in pairs)`` (arrays of one shape, or scalars) as one
    stacked division, the same bits: XLA:CPU makes a kernel of its own of every division whose
    result is read twice (it will not compute an expensive value twice), so divisions that do
    not depend on each other share one kernel this way."""
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for pair in pairs for x in pair))
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), shape)  # noqa: E731
    return tuple(jnp.stack([full(n) for n, _ in pairs]) / jnp.stack([full(d) for _, d in pairs]))


def t_two_sided(df, t2, use=None, otherwise=None):
    """The two-sided tail ``P(|T| >= t)`` of Student's t with ``df > 0`` degrees of freedom at
    ``t2 = t**2 >= 0`` (float32 arrays of one shape; ``t2 = inf`` gives 0, ``t2 = 0`` gives 1).
    ``use``/``otherwise``: see :func:`incomplete_beta`."""
    df, t2 = jnp.asarray(df, jnp.float32), jnp.asarray(t2, jnp.float32)
    r = t2 / df
    x, inv_r = quotients((1.0, 1.0 + r), (1.0, r))
    y = 1.0 / (1.0 + inv_r)  # x = df / (df + t2) and its complement y
    return incomplete_beta(0.5 * df, jnp.full_like(df, 0.5), x, y, -jnp.log1p(r),
                           -jnp.log1p(inv_r), use, otherwise)  # fmt: skip


def incomplete_beta(a, b, x, y, log_x, log_y, use=None, otherwise=None):
    """``I_x(a, b)`` elementwise for ``a, b > 0``, from ``x`` in ``[0, 1]``, ``y = 1 - x`` and
    both logarithms, each as accurate as the caller has them (float32 arrays of one shape).

    ``use`` (optional bool array): the elements whose value is wanted; the others give
    ``otherwise`` (a float array, default 1) and do not keep the loop running.

    Written for XLA:CPU's compile time (a kernel costs 10-20 ms, whatever its size): every
    value the loop needs and everything after it reads ride in one ``float32[7, ...]`` array,
    so that all the work before the loop is one kernel (each array that crosses a loop is a
    kernel of its own); an optimization barrier in the body keeps XLA from hoisting its
    invariant slices back out of the loop as arrays again.
    """
    direct = x < (a + 1.0) / (a + b + 2.0)  # the fraction converges fast; else by symmetry
    a, b = jnp.where(direct, a, b), jnp.where(direct, b, a)
    x, log_x, log_y = (
        jnp.where(direct, x, y),
        jnp.where(direct, log_x, log_y),
        jnp.where(direct, log_y, log_x),
    )
    tiny = _EPS / 2
    use = jnp.ones(x.shape, bool) if use is None else use
    otherwise = jnp.ones_like(x) if otherwise is None else jnp.asarray(otherwise, x.dtype)
    scale = jnp.exp(a * log_x + b * log_y - betaln(a, b))
    fixed = jnp.stack([a, b, x, scale, direct.astype(x.dtype), use.astype(x.dtype), otherwise])

    def numerator(step, a, b, x):  # d_step of DLMF 8.17.22 (d_1 = 1), one division
        m = ((step - 1) // 2).astype(jnp.float32)
        even, first = step % 2 == 0, m == 0
        top = jnp.where(
            even,
            jnp.where(first, -(a + b) * x, -(a + m) * (a + b + m) * x),
            m * (b - m) * x,
        )
        bottom = jnp.where(
            even,
            jnp.where(first, a + 1.0, (a + 2.0 * m) * (a + 2.0 * m + 1.0)),
            (a + 2.0 * m - 1.0) * (a + 2.0 * m),
        )
        return jnp.where(step == 1, 1.0, top / bottom)

    def body(state):  # (c, d) then (h, active), each one array: two kernels a step
        step, cd, ha, fixed = state
        step, fixed = jax.lax.optimization_barrier((step, fixed))  # no hoisted slices
        num = numerator(step, fixed[0], fixed[1], fixed[2])
        c = 1.0 + num / cd[0]
        c = jnp.where(jnp.abs(c) < tiny, tiny, c)
        d = 1.0 + num * cd[1]
        d = 1.0 / jnp.where(jnp.abs(d) < tiny, tiny, d)
        cd = jnp.stack([c, d])
        delta = cd[0] * cd[1]
        h, active = ha[0], (ha[1] > 0) & (fixed[5] > 0)  # (the first step: every ``use``)
        h = jnp.where(active, h * delta, h)
        active = active & (jnp.abs(delta - 1.0) > _EPS)
        return step + 1, cd, jnp.stack([h, active.astype(x.dtype)]), fixed

    def more(state):
        return (state[0] < MAX_STEPS) & jnp.any(state[2][1] > 0)

    h0 = jnp.full_like(x, tiny)
    start = (jnp.int32(1), jnp.stack([h0, jnp.zeros_like(x)]), jnp.stack([h0, jnp.ones_like(x)]),
             fixed)  # fmt: skip
    _, _, ha, fixed = jax.lax.while_loop(more, body, start)
    a, scale, direct, use, otherwise = fixed[0], fixed[3], fixed[4] > 0, fixed[5] > 0, fixed[6]
    result = ha[0] * scale / a
    return jnp.where(use, jnp.where(direct, result, 1.0 - result), otherwise)
