"""What the marker heights say about the sheet's numbers: the transfer error of many candidates, its
linearization, the directions the markers cannot see, the linearized L1 fit and a bootstrap over markers.

Shapes: C captures, m markers (20), k fitted parameters in log coordinates (``sheet_params``). Heights
are metres. ``real`` (C, m) are the measured heights, resting tilt included; ``sim`` (..., C, m) simulated
ones; ``xy`` (m, 2) the markers' centres in metres. ``jac`` (C, m, k) is d sim / d x, metres per unit of x.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog


def plane_columns(xy: np.ndarray) -> np.ndarray:
    """(m, 3): 1, x, y at the markers: the resting offset and tilt that capture removes."""
    return np.column_stack([np.ones(len(xy)), xy])


def level(real: np.ndarray, sim: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """real less the least-squares plane of real - sim, as ``hardware.register.remove_tilt`` (batched)."""
    a = plane_columns(xy)
    hat = a @ np.linalg.pinv(a)
    return real - (real - sim) @ hat.T


def transfer_errors(sim: np.ndarray, real: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(..., C): Eq. 2 of each capture with its resting tilt removed (capture's ``transfer_error``); NaN
    where a simulated height is not finite (a sheet that diverged)."""
    leveled = level(real, sim, xy)
    with np.errstate(invalid="ignore"):
        return np.abs(sim - leveled).sum(axis=-1) / np.abs(leveled).sum(axis=-1)


def projector(xy: np.ndarray, weights=None) -> np.ndarray:
    """(m, m): removes the (weighted) least-squares plane from values at the markers."""
    a = plane_columns(xy)
    w = np.ones(len(xy)) if weights is None else np.asarray(weights, float)
    fit = np.linalg.pinv(a.T @ (w[:, None] * a)) @ (a.T * w)
    return np.eye(len(xy)) - a @ fit


def leveled_relief(sim: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(C,): RMS of each capture's simulated marker heights less their plane: the scale of its shape."""
    return np.sqrt(np.mean((sim @ projector(xy).T) ** 2, axis=-1))


def null_candidates(jac: np.ndarray, relief: np.ndarray, xy: np.ndarray, rtol: float) -> np.ndarray:
    """(k, q): right singular vectors of the leveled, relief-scaled Jacobian whose singular value is below
    ``rtol`` of the largest: the directions the markers hardly or never see."""
    p = projector(xy)
    stacked = np.concatenate([(p @ jac[c]) / relief[c] for c in range(len(jac))])
    _, sv, vt = np.linalg.svd(stacked, full_matrices=True)
    sv = np.concatenate([sv, np.zeros(vt.shape[0] - len(sv))])
    return vt[sv < rtol * max(sv.max(), 1e-300)].T


def unexplained_change(changes, jac: np.ndarray, other: np.ndarray, xy: np.ndarray, relief: np.ndarray):
    """How much of the height changes that steps along a suspect direction made is left once the linear
    effects of the other directions are fitted to them.

    changes: a list of (C, m) changes, for steps of ``step`` along the suspect; other (k, k - 1): the other
    directions. A direction the markers cannot see moves them only as far as the Jacobian's error along it
    mixes in the others, which the fit explains; a real direction, however weak, moves them in a way no
    other direction can (its effect is orthogonal to theirs), which stays. Returns the largest relative
    RMS change left (over steps and captures) and, per step, the fitted coefficients of ``other``."""
    p = projector(xy)
    a = np.concatenate([(p @ jac[c] @ other) / relief[c] for c in range(len(jac))])
    left, coefs = 0.0, []
    for d in changes:
        b = np.concatenate([(p @ d[c]) / relief[c] for c in range(len(jac))])
        coef = np.linalg.lstsq(a, b, rcond=None)[0] if a.shape[1] else np.zeros(0)
        rest = (b - a @ coef).reshape(len(jac), -1)
        left = max(left, float(np.sqrt(np.mean(rest**2, axis=1)).max()))
        coefs.append(coef)
    return left, coefs


def snap(d: np.ndarray, angle: float = 0.15) -> np.ndarray:
    """The direction with equal entries (up to sign) on d's large entries and zero elsewhere, if it lies
    within ``angle`` (rad) of d; else d. An invariance of the physics is a power law with small exponents
    (all moduli times one factor), which is such a direction in log coordinates, while the Jacobian's
    estimate of it is off by its finite-difference error."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    simple = np.where(np.abs(d) >= 0.5 * np.abs(d).max(), np.sign(d), 0.0)
    simple /= np.linalg.norm(simple)
    return simple if np.arccos(min(1.0, abs(float(simple @ d)))) < angle else d


def curvature_covariance(real, sim, jac, xy, basis) -> np.ndarray:
    """(k, k): the fit's covariance in log coordinates from the curvature of the cost, within ``basis``
    (k, q): (pi/2) s^2 B (B' X' X B)^-1 B', X the leveled Jacobian of every capture stacked and s the
    residuals' RMS (the markers' scatter, with the degrees of freedom the planes and the fit took). pi/2
    is the variance of an L1 fit against a least-squares one under Gaussian scatter."""
    p = projector(xy)
    x = np.concatenate([p @ jac[c] @ basis for c in range(len(jac))])
    r = np.concatenate([p @ (real[c] - sim[c]) for c in range(len(jac))])
    dof = max(len(r) - 3 * len(jac) - basis.shape[1], 1)
    scatter = float(r @ r) / dof
    return np.pi / 2 * scatter * basis @ np.linalg.pinv(x.T @ x) @ basis.T


def complement(null: np.ndarray, k: int) -> np.ndarray:
    """(k, k - q): an orthonormal basis of the directions orthogonal to the null ones (k, q)."""
    if null.shape[1] == 0:
        return np.eye(k)
    u, _, _ = np.linalg.svd(null, full_matrices=True)
    return u[:, null.shape[1]:]


def l1_fit(y: np.ndarray, design: np.ndarray, w: np.ndarray, basis: np.ndarray, lower, upper) -> np.ndarray:
    """z minimizing sum w |y - design z| subject to lower <= basis z <= upper (a linear program).

    y (N,), design (N, q), w (N,) >= 0, basis (k, q); returns (q,)."""
    n, q = design.shape
    k = basis.shape[0]
    cost = np.concatenate([np.zeros(q), w])
    eye = np.eye(n)
    a_ub = np.block([[design, -eye], [-design, -eye], [basis, np.zeros((k, n))], [-basis, np.zeros((k, n))]])
    b_ub = np.concatenate([y, -y, upper, -np.asarray(lower)])
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * q + [(0, None)] * n, method="highs")
    if res.status != 0:
        raise RuntimeError(f"the linearized fit failed: {res.message}")
    return res.x[:q]


def linear_step(real, sim, jac, xy, denominators, basis, lower, upper, weights=None) -> np.ndarray:
    """The step dx (k,) = basis z that minimizes the linearized cost: the sum over captures of
    sum_j |leveled (real - sim - jac dx)_j| / denominator, within lower <= dx <= upper. weights (C, m):
    markers counted so many times (a bootstrap draw); the plane is then refitted to the drawn markers."""
    ys, xs, ws = [], [], []
    for c in range(len(real)):
        wc = np.ones(real.shape[1]) if weights is None else weights[c]
        p = projector(xy, wc)
        keep = wc > 0
        ys.append((p @ (real[c] - sim[c]))[keep])
        xs.append((p @ jac[c] @ basis)[keep])
        ws.append(wc[keep] / denominators[c])
    z = l1_fit(np.concatenate(ys), np.concatenate(xs), np.concatenate(ws), basis, lower, upper)
    return basis @ z


def bootstrap(real, sim, jac, xy, denominators, basis, lower, upper, replicates: int, rng) -> np.ndarray:
    """(replicates, k): linearized refits (steps from the current point) with each capture's markers drawn
    with replacement. Their spread is the fit's uncertainty."""
    C, m = real.shape
    out = np.zeros((replicates, basis.shape[0]))
    for b in range(replicates):
        counts = np.stack([np.bincount(rng.integers(0, m, m), minlength=m) for _ in range(C)]).astype(float)
        out[b] = linear_step(real, sim, jac, xy, denominators, basis, lower, upper, counts)
    return out


def rref(a: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, list[int]]:
    """Reduced row echelon form of a (q, k) and its pivot columns."""
    r = np.array(a, float)
    pivots, row = [], 0
    for col in range(r.shape[1]):
        if row >= r.shape[0]:
            break
        best = row + int(np.argmax(np.abs(r[row:, col])))
        if abs(r[best, col]) < tol:
            continue
        r[[row, best]] = r[[best, row]]
        r[row] /= r[row, col]
        for other in range(r.shape[0]):
            if other != row:
                r[other] -= r[other, col] * r[row]
        pivots.append(col)
        row += 1
    return r, pivots


def determined_combinations(null: np.ndarray, tol: float = 0.05) -> tuple[list[int], dict[int, np.ndarray]]:
    """For null directions (k, q): the pivots (parameters held at their start: one per direction) and, for
    each other parameter the directions touch, the exponents c (k,) of the product prod x_i^c_i that the
    markers determine (c is orthogonal to every null direction). Exponents are rounded to 0.01."""
    if null.shape[1] == 0:
        return [], {}
    r, pivots = rref(null.T, tol)
    combos = {}
    for col in range(r.shape[1]):
        if col in pivots or np.all(np.abs(r[:, col]) < tol):
            continue
        c = np.zeros(r.shape[1])
        c[col] = 1.0
        for i, p in enumerate(pivots):
            c[p] = -np.round(r[i, col], 2)
        combos[col] = c
    return pivots, combos
