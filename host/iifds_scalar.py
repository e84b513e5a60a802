"""The IIFDS step of host/iifds.py written with Python floats, for a handful of obstacles.

Same equations, same guards, same statuses as `host.iifds.flow_velocity` (a test holds the two
equal to 1e-12 on random inputs). Why a second form: a numpy call on a (6, 3) array costs
0.5-3 us on the 2-core bench machine whatever its size, and the vectorised step needs about
60 of them (about 100 us); with K <= SCALAR_MAX_K obstacles plain float arithmetic does the
same step in a fraction of that (docs/PLANNER.md has the measurements). The numpy form stays
the reference and is used for larger K.
"""

from __future__ import annotations

import math

from host.planner_config import PlannerConfig

SCALAR_MAX_K = 12

# Per-obstacle row (host.iifds.prepare builds them):
# (cx, cy, cz, ax, ay, az, 2p, 2q, 2r, vx, vy, vz, 1/(2 e_min), is_sphere, 1/r^2)
# is_sphere: p = q = r = 1 and a = b = c (eq. 13 without powers).
Row = tuple


def flow(px: float, py: float, pz: float, gx: float, gy: float, gz: float, rows: tuple[Row, ...],
         moving: bool, cfg: PlannerConfig, sphere_rows: tuple | None = None) -> tuple[float, float, float, str]:
    """(u_bar_x, u_bar_y, u_bar_z, status value) of eq. (31); see host/iifds.py for the math.

    `sphere_rows` (cx, cy, cz, 1/R^2, 2/R^2, R) per obstacle, given when every obstacle is a
    sphere, selects the static-sphere path (the paper's scenarios), about 1.5x cheaper again.

    One pass over the obstacles computes everything that does not depend on the weights:
    per obstacle, M_k (u - v) = (u - v) + nu_k q_k with nu_k = n_k . (u - v) and
    q_k = t_k / (Gamma^(1/sigma_k) |n_k|) - n_k / (Gamma^(1/rho_k) |n_k|^2)   (eq. 20, |t_k| = 1);
    the weights (eqs. 17-18) and v (eqs. 29-30) follow, then the weighted sum.
    """
    tx_, ty_, tz_ = gx - px, gy - py, gz - pz
    d_goal = math.sqrt(tx_ * tx_ + ty_ * ty_ + tz_ * tz_)
    if d_goal <= cfg.goal_tolerance_m:
        return 0.0, 0.0, 0.0, "at_goal"
    speed = cfg.speed_mps
    k_u = speed / d_goal
    ux, uy, uz = tx_ * k_u, ty_ * k_u, tz_ * k_u                      # eq. (14)
    if not rows:
        return ux, uy, uz, "ok"
    if sphere_rows is not None and not moving and not cfg.ignore_when_leaving:
        out = static_sphere_stepper(sphere_rows, gx, gy, gz, cfg)(px, py, pz)
        if out is not None:
            return out
        return _escape(rows, px, py, pz, ux, uy, uz, speed)
    law = cfg.adaptation
    adaptive = law != "constant"
    surface = law == "surface"
    rho0, sigma0, floor = cfg.rho0, cfg.sigma0, cfg.coefficient_floor
    inv_rho = inv_sigma = 0.0
    if not adaptive:
        inv_rho, inv_sigma = 1.0 / max(rho0, floor), 1.0 / max(sigma0, floor)
    c_th, s_th = math.cos(cfg.theta), math.sin(cfg.theta)
    exp, sqrt = math.exp, math.sqrt
    gm1s, ns, qs, ts = [], [], [], []
    for (cx, cy, cz, ax, ay, az, ex, ey, ez, _vx, _vy, _vz, inv, sph, inv_r2) in rows:
        dx, dy, dz = px - cx, py - cy, pz - cz
        if sph:                                                        # eqs. (13), (23), sphere
            dd = dx * dx + dy * dy + dz * dz
            g = dd * inv_r2
            k2 = 2.0 * inv_r2
            nx, ny, nz = dx * k2, dy * k2, dz * k2
        else:                                                          # eqs. (13), (23), general
            rx, ry, rz = abs(dx / ax), abs(dy / ay), abs(dz / az)
            wx, wy, wz = rx ** (ex - 1.0), ry ** (ey - 1.0), rz ** (ez - 1.0)
            g = wx * rx + wy * ry + wz * rz
            nx = math.copysign(ex * wx / ax, dx)
            ny = math.copysign(ey * wy / ay, dy)
            nz = math.copysign(ez * wz / az, dz)
            dd = dx * dx + dy * dy + dz * dz
        if g <= 1.0:                                                   # on or inside: escape
            return _escape(rows, px, py, pz, ux, uy, uz, speed)
        if adaptive:                                                   # eqs. (21)-(22)
            if surface:
                dist = sqrt(dd)
                d_obs = dist * (1.0 - (1.0 / sqrt(g) if sph else g ** (-inv)))
            else:
                d_obs = sqrt(dd)
            x = d_goal * d_obs
            factor = exp(1.0 - 1.0 / x) if x > 1e-300 else 0.0
            inv_rho = 1.0 / max(rho0 * factor, floor)
            inv_sigma = 1.0 / max(sigma0 * factor, floor)
        r2sq = nx * nx + ny * ny                                       # eqs. (24)-(27)
        nn = r2sq + nz * nz
        r3 = sqrt(nn)
        r2 = sqrt(r2sq)
        if r2 <= 1e-12 * r3:
            t0, t1, t2 = c_th, (s_th if nz > 0 else -s_th if nz < 0 else 0.0), 0.0
        else:
            kk = s_th / r3
            t0, t1, t2 = (c_th * ny + kk * nx * nz) / r2, (-c_th * nx + kk * ny * nz) / r2, -kk * r2
        ct = g ** -inv_sigma / r3                                      # eq. (20), tangential
        cn = g ** -inv_rho / nn                                        # eq. (20), repulsive
        qs.append((ct * t0 - cn * nx, ct * t1 - cn * ny, ct * t2 - cn * nz))
        ns.append((nx, ny, nz))
        ts.append((t0, t1, t2))
        gm1s.append(g - 1.0)
    K = len(gm1s)
    if K == 1:                                                         # eqs. (17)-(18)
        ws = (1.0,)
    else:
        raw = []
        for gk in gm1s:
            w = 1.0
            for gi in gm1s:  # the i = k factor is 1/2 for every k: normalisation removes it
                w *= gi / (gi + gk)
            raw.append(w)
        total = sum(raw)
        ws = [w / total for w in raw]
    if moving:                                                         # eqs. (29)-(30)
        lam = cfg.lambda_
        vx = vy = vz = 0.0
        for w, gk1, row in zip(ws, gm1s, rows):
            e = w * exp(-gk1 / lam)
            vx += e * row[9]
            vy += e * row[10]
            vz += e * row[11]
        ux, uy, uz = ux - vx, uy - vy, uz - vz
    leaving_off = cfg.ignore_when_leaving
    ox, oy, oz = ux, uy, uz
    for w, (nx, ny, nz), (qx, qy, qz) in zip(ws, ns, qs):
        nu = nx * ux + ny * uy + nz * uz
        if leaving_off and nu >= 0.0:
            continue
        c = w * nu
        ox += c * qx
        oy += c * qy
        oz += c * qz
    if moving:
        ox, oy, oz = ox + vx, oy + vy, oz + vz                         # eq. (31)
    s2 = ox * ox + oy * oy + oz * oz
    cap = cfg.speed_cap * speed
    if s2 > cap * cap:
        k_c = cap / sqrt(s2)
        return ox * k_c, oy * k_c, oz * k_c, "ok"
    if s2 < (cfg.stagnation_ratio * speed) ** 2:
        t = ts[max(range(K), key=ws.__getitem__)]
        return -speed * t[0], -speed * t[1], -speed * t[2], "stagnation"
    return ox, oy, oz, "ok"


def _escape(rows, px, py, pz, ux, uy, uz, speed):
    """Inside or on an obstacle: leave along the outward normal of the smallest Gamma."""
    best = None
    for (cx, cy, cz, ax, ay, az, ex, ey, ez, *_rest) in rows:
        dx, dy, dz = px - cx, py - cy, pz - cz
        rx, ry, rz = abs(dx / ax), abs(dy / ay), abs(dz / az)
        g = rx ** ex + ry ** ey + rz ** ez
        if best is None or g < best[0]:
            n = (math.copysign(ex * rx ** (ex - 1.0) / ax, dx), math.copysign(ey * ry ** (ey - 1.0) / ay, dy),
                 math.copysign(ez * rz ** (ez - 1.0) / az, dz))
            best = (g, n)
    n = best[1]
    norm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if norm == 0.0:  # exactly at the centre: any direction leaves; take the goal's
        return ux, uy, uz, "inside_obstacle"
    return n[0] * speed / norm, n[1] * speed / norm, n[2] * speed / norm, "inside_obstacle"


def static_sphere_stepper(sphere_rows: tuple, gx: float, gy: float, gz: float, cfg: PlannerConfig):
    """`flow` for static spheres and a fixed goal, as a closure over every constant.

    Whole-path planning calls this once per step (hundreds of times per path), so the
    settings are read once here and live in closure cells; per step there are two passes
    over the obstacles and no per-obstacle tuples. The closure returns None when P is on or
    inside a sphere (the caller falls back to `flow`, which returns the escape velocity).
    """
    speed, tol = cfg.speed_mps, cfg.goal_tolerance_m
    law = cfg.adaptation
    rho0, sigma0, floor = cfg.rho0, cfg.sigma0, cfg.coefficient_floor
    adaptive, surface = law != "constant", law == "surface"
    const_inv_rho, const_inv_sigma = 1.0 / max(rho0, floor), 1.0 / max(sigma0, floor)
    c_th, s_th = math.cos(cfg.theta), math.sin(cfg.theta)
    cap2 = (cfg.speed_cap * speed) ** 2
    stag2 = (cfg.stagnation_ratio * speed) ** 2
    single = len(sphere_rows) == 1
    exp, sqrt = math.exp, math.sqrt

    def step(px: float, py: float, pz: float):
        tx_, ty_, tz_ = gx - px, gy - py, gz - pz
        d_goal = sqrt(tx_ * tx_ + ty_ * ty_ + tz_ * tz_)
        if d_goal <= tol:
            return 0.0, 0.0, 0.0, "at_goal"
        k_u = speed / d_goal
        ux, uy, uz = tx_ * k_u, ty_ * k_u, tz_ * k_u                  # eq. (14)
        gm1s = []
        for (cx, cy, cz, inv_r2, _k2, _r) in sphere_rows:
            dx, dy, dz = px - cx, py - cy, pz - cz
            g = (dx * dx + dy * dy + dz * dz) * inv_r2                 # eq. (13)
            if g <= 1.0:
                return None
            gm1s.append(g - 1.0)
        if single:                                                     # eqs. (17)-(18)
            ws = (1.0,)
            total = 1.0
        else:
            ws = []
            for gk in gm1s:
                w = 1.0
                for gi in gm1s:  # the i = k factor is 1/2 for every k: normalisation removes it
                    w *= gi / (gi + gk)
                ws.append(w)
            total = sum(ws)
        inv_rho, inv_sigma = const_inv_rho, const_inv_sigma
        ox = oy = oz = 0.0
        best_w, best_t = -1.0, None
        for (cx, cy, cz, inv_r2, k2, r), w, gm1 in zip(sphere_rows, ws, gm1s):
            dx, dy, dz = px - cx, py - cy, pz - cz
            g = gm1 + 1.0
            nx, ny, nz = dx * k2, dy * k2, dz * k2                      # eq. (23)
            if adaptive:                                               # eqs. (21)-(22)
                dist = sqrt(dx * dx + dy * dy + dz * dz)
                x = d_goal * (dist - r if surface else dist)
                factor = exp(1.0 - 1.0 / x) if x > 1e-300 else 0.0
                rr, ss = rho0 * factor, sigma0 * factor
                inv_rho = 1.0 / (rr if rr > floor else floor)
                inv_sigma = 1.0 / (ss if ss > floor else floor)
            r2sq = nx * nx + ny * ny                                   # eqs. (24)-(27)
            nn = r2sq + nz * nz
            r3 = sqrt(nn)
            r2 = sqrt(r2sq)
            if r2 <= 1e-12 * r3:
                t0, t1, t2 = c_th, (s_th if nz > 0 else -s_th if nz < 0 else 0.0), 0.0
            else:
                kk = s_th / r3
                t0, t1, t2 = (c_th * ny + kk * nx * nz) / r2, (-c_th * nx + kk * ny * nz) / r2, -kk * r2
            if w > best_w:
                best_w, best_t = w, (t0, t1, t2)
            c = w * (nx * ux + ny * uy + nz * uz)                      # w_k n_k . u
            ct = c * g ** -inv_sigma / r3                              # eq. (20), tangential
            cn = c * g ** -inv_rho / nn                                # eq. (20), repulsive
            ox += ct * t0 - cn * nx
            oy += ct * t1 - cn * ny
            oz += ct * t2 - cn * nz
        inv_total = 1.0 / total
        ox, oy, oz = ux + ox * inv_total, uy + oy * inv_total, uz + oz * inv_total
        s2 = ox * ox + oy * oy + oz * oz
        if s2 > cap2:
            k_c = sqrt(cap2 / s2)
            return ox * k_c, oy * k_c, oz * k_c, "ok"
        if s2 < stag2:
            return -speed * best_t[0], -speed * best_t[1], -speed * best_t[2], "stagnation"
        return ox, oy, oz, "ok"

    return step
