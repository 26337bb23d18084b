/* See joint_kinematics.h. Python semantics kept on purpose: max(a, b) keeps a unless
 * b > a, min(a, b) keeps a unless b < a, math.hypot is CPython's (not libm's), and the
 * build forbids contracting a * b + c into an FMA (CMakeLists.txt). */
#include "joint_kinematics.h"

#include <math.h>

#define EPS_MM 1e-9
#define MAX_NEWTON 20
#define NEWTON_TOL_DEG 1e-4
#define TWO_PI (2.0 * M_PI)

typedef struct { double x, y; } vec2;
typedef struct { double p[4]; } pose4;
typedef struct { pose4 pose; int contact, wedged; } motion;

static const double DEG_TO_RAD = M_PI / 180.0; /* math.radians */
static const double RAD_TO_DEG = 180.0 / M_PI; /* math.degrees */

static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* math.hypot(x, y) of CPython 3.11 (vector_norm of Modules/mathmodule.c: Veltkamp-Dekker
 * squares, compensated sum, one differential correction of the square root). */
static double py_hypot(double x, double y) {
    const double T27 = 134217729.0;
    double v[2], max = 0.0, csum = 1.0, frac1 = 0.0, frac2 = 0.0, frac3 = 0.0;
    double scale, oldcsum, t, hi, lo, h, w;
    int max_e, i;
    v[0] = fabs(x);
    v[1] = fabs(y);
    if (isnan(v[0]) || isnan(v[1])) {
        if (isinf(v[0]) || isinf(v[1])) return INFINITY;
        return NAN;
    }
    for (i = 0; i < 2; i++)
        if (v[i] > max) max = v[i];
    if (isinf(max)) return max;
    if (max == 0.0) return max;
    frexp(max, &max_e);
    if (max_e < -1023) { /* subnormal range: divide by max instead of scaling */
        for (i = 0; i < 2; i++) {
            w = v[i] / max;
            w = w * w;
            oldcsum = csum;
            csum += w;
            frac1 += (oldcsum - csum) + w;
        }
        return max * sqrt(csum - 1.0 + frac1);
    }
    scale = ldexp(1.0, -max_e);
    for (i = 0; i < 2; i++) {
        w = v[i] * scale;
        t = w * T27;
        hi = t - (t - w);
        lo = w - hi;
        w = hi * hi;
        oldcsum = csum;
        csum += w;
        frac1 += (oldcsum - csum) + w;
        w = 2.0 * hi * lo;
        oldcsum = csum;
        csum += w;
        frac2 += (oldcsum - csum) + w;
        frac3 += lo * lo;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
    w = h;
    t = w * T27;
    hi = t - (t - w);
    lo = w - hi;
    w = -hi * hi;
    oldcsum = csum;
    csum += w;
    frac1 += (oldcsum - csum) + w;
    w = -2.0 * hi * lo;
    oldcsum = csum;
    csum += w;
    frac2 += (oldcsum - csum) + w;
    w = -lo * lo;
    oldcsum = csum;
    csum += w;
    frac3 += (oldcsum - csum) + w;
    w = csum - 1.0 + (frac1 + frac2 + frac3);
    return (h + w / (2.0 * h)) / scale;
}

static double norm2(vec2 v) { return py_hypot(v.x, v.y); }

static double exit_distance(vec2 p, vec2 u, double radius) {
    double pu = p.x * u.x + p.y * u.y;
    double pp = p.x * p.x + p.y * p.y;
    double disc = pu * pu - (pp - radius * radius);
    return py_max(0.0, -pu + sqrt(py_max(disc, 0.0)));
}

static double axis_travel(double e, double d, double t) {
    double t_sat = py_max(0.0, e - d), rest;
    if (t <= t_sat) return t;
    rest = py_min(e, d);
    return e - rest * exp(-(t - t_sat) / d);
}

static vec2 slide(vec2 q, double psi, double s, double radius, double friction) {
    double phi0 = atan2(q.y, q.x);
    double gap = remainder(psi - phi0, TWO_PI);
    double beta = atan(friction), target, half, phi;
    vec2 out;
    if (fabs(gap) <= beta || fabs(fabs(gap) - M_PI) < 1e-12) return q;
    target = psi - copysign(beta, gap);
    half = remainder(phi0 - target, TWO_PI) / 2.0;
    phi = target + 2.0 * atan(tan(half) * exp(-s / (radius * cos(beta))));
    out.x = radius * cos(phi);
    out.y = radius * sin(phi);
    return out;
}

static void crossings(const jk_joint *j, const pose4 *pose, vec2 *bottom, vec2 *top) {
    double tx = tan(pose->p[0] * DEG_TO_RAD), ty = tan(pose->p[1] * DEG_TO_RAD);
    double sx = pose->p[2], sy = pose->p[3];
    bottom->x = sx - j->lever_mm * tx;
    bottom->y = sy - j->lever_mm * ty;
    top->x = sx - j->top_lever_mm * tx;
    top->y = sy - j->top_lever_mm * ty;
}

static pose4 make_pose(const jk_joint *j, vec2 head, vec2 bottom) {
    double tx = (head.x - bottom.x) / j->lever_mm, ty = (head.y - bottom.y) / j->lever_mm;
    pose4 out = {{atan(tx) * RAD_TO_DEG, atan(ty) * RAD_TO_DEG, head.x, head.y}};
    return out;
}

static pose4 pivot(const jk_joint *j, const pose4 *pose, vec2 u, vec2 q, double psi,
                   double s, int which) {
    vec2 held = slide(q, psi, s, j->clearance_mm, j->friction), bottom, head;
    head.x = pose->p[2] + s * u.x;
    head.y = pose->p[3] + s * u.y;
    if (which == JK_BOTTOM) {
        bottom = held;
    } else {
        double k = j->lever_mm / j->top_lever_mm;
        bottom.x = head.x + k * (held.x - head.x);
        bottom.y = head.y + k * (held.y - head.y);
    }
    return make_pose(j, head, bottom);
}

static double other_gap(const jk_joint *j, const pose4 *pose, int which) {
    vec2 bottom, top;
    crossings(j, pose, &bottom, &top);
    return j->clearance_mm - norm2(which == JK_BOTTOM ? top : bottom);
}

static int other_outside(const jk_joint *j, const pose4 *pose, int which) {
    return other_gap(j, pose, which) < -(j->clearance_mm * 1e-9 + 1e-9);
}

static double gap_after(const jk_joint *j, const pose4 *pose, vec2 u, vec2 q, double psi,
                        int which, double s) {
    pose4 p = pivot(j, pose, u, q, psi, s, which);
    return other_gap(j, &p, which);
}

/* _root (Illinois regula falsi) on gap_after. */
static double root_gap(const jk_joint *j, const pose4 *pose, vec2 u, vec2 q, double psi,
                       int which, double lo, double hi) {
    const double tol = 1e-7;
    double f_lo = gap_after(j, pose, u, q, psi, which, lo);
    double f_hi = gap_after(j, pose, u, q, psi, which, hi);
    double mid, f_mid;
    int side = 0, it;
    for (it = 0; it < 60; it++) {
        if (hi - lo <= tol) break;
        mid = f_hi != f_lo ? (lo * f_hi - hi * f_lo) / (f_hi - f_lo) : 0.5 * (lo + hi);
        if (!(lo < mid && mid < hi)) mid = 0.5 * (lo + hi);
        f_mid = gap_after(j, pose, u, q, psi, which, mid);
        if (f_mid >= 0.0) {
            lo = mid;
            f_lo = f_mid;
            if (side == 1) f_hi *= 0.5;
            side = 1;
        } else {
            hi = mid;
            f_hi = f_mid;
            if (side == -1) f_lo *= 0.5;
            side = -1;
        }
        if (fabs(f_mid) < 1e-11) break;
    }
    return lo;
}

static motion predict_line(const jk_joint *j, const pose4 *pose, vec2 move) {
    double length = norm2(move), psi, c = j->clearance_mm, s_bottom, s_top, s_hit, done;
    vec2 u, bottom, top, held, q, b2, t2;
    motion m;
    pose4 current, end, probe;
    int which, other, k;
    m.wedged = 0;
    if (length < EPS_MM) {
        m.pose = *pose;
        m.contact = JK_NONE;
        return m;
    }
    u.x = move.x / length;
    u.y = move.y / length;
    psi = atan2(u.y, u.x);
    crossings(j, pose, &bottom, &top);
    s_bottom = exit_distance(bottom, u, c);
    s_top = exit_distance(top, u, c);
    s_hit = py_min(s_bottom, s_top);
    if (length <= s_hit) {
        m.pose = *pose;
        m.pose.p[2] = pose->p[2] + move.x;
        m.pose.p[3] = pose->p[3] + move.y;
        m.contact = JK_NONE;
        return m;
    }
    which = s_bottom <= s_top ? JK_BOTTOM : JK_TOP;
    held = which == JK_BOTTOM ? bottom : top;
    current = *pose;
    current.p[2] = pose->p[2] + s_hit * u.x;
    current.p[3] = pose->p[3] + s_hit * u.y;
    q.x = held.x + s_hit * u.x;
    q.y = held.y + s_hit * u.y;
    done = s_hit;
    for (k = 0; k < 3; k++) { /* at most bottom -> top -> bottom switches */
        double lo;
        end = pivot(j, &current, u, q, psi, length - done, which);
        if (!other_outside(j, &end, which)) {
            m.pose = end;
            m.contact = which;
            return m;
        }
        lo = root_gap(j, &current, u, q, psi, which, 0.0, length - done);
        current = pivot(j, &current, u, q, psi, lo, which);
        done += lo;
        other = which == JK_BOTTOM ? JK_TOP : JK_BOTTOM;
        crossings(j, &current, &b2, &t2);
        q = other == JK_BOTTOM ? b2 : t2;
        probe = pivot(j, &current, u, q, psi, py_min(1e-4, length - done), other);
        if (other_outside(j, &probe, other)) {
            m.pose = current;
            m.contact = which;
            m.wedged = 1;
            return m;
        }
        which = other;
    }
    m.pose = current;
    m.contact = which;
    m.wedged = 1;
    return m;
}

static motion predict(const jk_joint *j, const pose4 *pose, vec2 move) {
    vec2 points[3], last = {0.0, 0.0}, seg;
    int n = 1, i, contact = JK_NONE;
    pose4 current = *pose;
    motion step;
    double d = j->saturation_mm, ex = fabs(move.x), ey = fabs(move.y);
    if (d <= 0.0 || py_max(ex, ey) <= d) {
        points[0] = move;
    } else { /* stage_path: where each axis leaves its speed limit, then the target */
        double t_x = py_max(0.0, ex - d), t_y = py_max(0.0, ey - d);
        double ts[2] = {py_min(t_x, t_y), py_max(t_x, t_y)};
        for (i = 0; i < 2; i++) {
            points[i].x = copysign(axis_travel(ex, d, ts[i]), move.x);
            points[i].y = copysign(axis_travel(ey, d, ts[i]), move.y);
        }
        points[2] = move;
        n = 3;
    }
    for (i = 0; i < n; i++) {
        seg.x = points[i].x - last.x;
        seg.y = points[i].y - last.y;
        step = predict_line(j, &current, seg);
        current = step.pose;
        last = points[i];
        if (step.contact != JK_NONE) contact = step.contact;
        if (step.wedged) {
            step.pose = current;
            step.contact = contact;
            return step;
        }
    }
    step.pose = current;
    step.contact = contact;
    step.wedged = 0;
    return step;
}

int jk_abi_version(void) { return JK_ABI_VERSION; }

int jk_predict(const jk_joint *j, const double *pose, const double *move, double *out) {
    pose4 p = {{pose[0], pose[1], pose[2], pose[3]}};
    vec2 mv = {move[0], move[1]};
    motion m = predict(j, &p, mv);
    int i;
    for (i = 0; i < 4; i++) out[i] = m.pose.p[i];
    return m.contact | (m.wedged ? JK_WEDGED : 0);
}

double jk_wall_gap(const jk_joint *j, const double *pose) {
    pose4 p = {{pose[0], pose[1], pose[2], pose[3]}};
    vec2 bottom, top;
    crossings(j, &p, &bottom, &top);
    return j->clearance_mm - py_max(norm2(bottom), norm2(top));
}

/* ------------------------------------------------------------------ inverse models */
enum { AXES_XY = 0, AXES_X = 1, AXES_Y = 2 };

static vec2 residual(const jk_joint *j, const pose4 *pose, vec2 move, vec2 target, int axes) {
    motion m = predict(j, pose, move);
    vec2 r = {m.pose.p[0] - target.x, m.pose.p[1] - target.y};
    if (axes == AXES_X) r.y = 0.0;
    else if (axes == AXES_Y) r.x = 0.0;
    return r;
}

static void jacobian(const jk_joint *j, const pose4 *pose, vec2 move, vec2 r, vec2 target,
                     int axes, double jac[2][2]) {
    const double h = 1e-5;
    int c;
    jac[0][0] = jac[0][1] = jac[1][0] = jac[1][1] = 0.0;
    for (c = 0; c < 2; c++) {
        vec2 probe = move, rp;
        if ((axes == AXES_X && c == 1) || (axes == AXES_Y && c == 0)) continue;
        if (c == 0) probe.x = move.x + h;
        else probe.y = move.y + h;
        rp = residual(j, pose, probe, target, axes);
        jac[0][c] = (rp.x - r.x) / h;
        jac[1][c] = (rp.y - r.y) / h;
    }
}

/* _solve_2x2; returns 0 where the Python returns None. */
static int solve_2x2(double jac[2][2], vec2 r, int axes, vec2 *step) {
    double a = jac[0][0], b = jac[0][1], c = jac[1][0], d = jac[1][1], det;
    if (axes == AXES_X) {
        if (fabs(a) < 1e-12) return 0;
        step->x = r.x / a;
        step->y = 0.0;
        return 1;
    }
    if (axes == AXES_Y) {
        if (fabs(d) < 1e-12) return 0;
        step->x = 0.0;
        step->y = r.y / d;
        return 1;
    }
    det = a * d - b * c;
    if (fabs(det) < 1e-12) return 0;
    step->x = (d * r.x - b * r.y) / det;
    step->y = (a * r.y - c * r.x) / det;
    return 1;
}

static vec2 newton(const jk_joint *j, const pose4 *pose, vec2 target, vec2 guess, int axes) {
    vec2 move = guess, r = residual(j, pose, move, target, axes), best = move;
    double best_err = py_max(fabs(r.x), fabs(r.y)), jac[2][2];
    int have_jac = 0, it, i;
    for (it = 0; it < MAX_NEWTON; it++) {
        vec2 step, next, r_new;
        double limit, n, err;
        if (best_err < NEWTON_TOL_DEG) break;
        if (!have_jac) {
            jacobian(j, pose, move, r, target, axes, jac);
            have_jac = 1;
        }
        if (!solve_2x2(jac, r, axes, &step)) break;
        limit = py_max(0.25 * norm2(move), 0.05);
        n = norm2(step);
        if (n > limit) {
            step.x = step.x * limit / n;
            step.y = step.y * limit / n;
        }
        next.x = move.x - step.x;
        next.y = move.y - step.y;
        r_new = residual(j, pose, next, target, axes);
        err = py_max(fabs(r_new.x), fabs(r_new.y));
        if (err < best_err) {
            best = next;
            best_err = err;
        } else if (err > 2.0 * best_err) {
            have_jac = 0;
        }
        if (have_jac) { /* Broyden */
            double dx[2] = {-step.x, -step.y}, rn[2] = {r_new.x, r_new.y}, ro[2] = {r.x, r.y};
            double dd = dx[0] * dx[0] + dx[1] * dx[1];
            if (dd > 0) {
                for (i = 0; i < 2; i++) {
                    double pred = jac[i][0] * dx[0] + jac[i][1] * dx[1];
                    double corr = (rn[i] - ro[i]) - pred;
                    jac[i][0] += corr * dx[0] / dd;
                    jac[i][1] += corr * dx[1] / dd;
                }
            }
        }
        move = next;
        r = r_new;
    }
    return best;
}

static vec2 short_of_wedging(const jk_joint *j, const pose4 *pose, vec2 move) {
    double lo = 0.0, hi = 1.0, mid;
    vec2 out;
    int i;
    if (!predict(j, pose, move).wedged) return move;
    for (i = 0; i < 25; i++) {
        vec2 probe;
        mid = 0.5 * (lo + hi);
        probe.x = mid * move.x;
        probe.y = mid * move.y;
        if (predict(j, pose, probe).wedged) hi = mid;
        else lo = mid;
    }
    out.x = hi * move.x;
    out.y = hi * move.y;
    return out;
}

void jk_rotation_move(const jk_joint *j, const double *pose, const double *dtheta,
                      int axes, double other_mm, double *out) {
    pose4 p = {{pose[0], pose[1], pose[2], pose[3]}};
    vec2 target = {pose[0] + dtheta[0], pose[1] + dtheta[1]};
    vec2 t0 = {tan(pose[0] * DEG_TO_RAD), tan(pose[1] * DEG_TO_RAD)};
    vec2 t1 = {tan(target.x * DEG_TO_RAD), tan(target.y * DEG_TO_RAD)};
    vec2 delta = {t1.x - t0.x, t1.y - t0.y}, u, bottom, top, guess, move;
    double size, reach;
    if (axes == AXES_X) delta.y = 0.0;
    else if (axes == AXES_Y) delta.x = 0.0;
    size = norm2(delta);
    if (size < 1e-12) {
        out[0] = axes == AXES_Y ? other_mm : 0.0;
        out[1] = axes == AXES_X ? other_mm : 0.0;
        return;
    }
    u.x = delta.x / size;
    u.y = delta.y / size;
    crossings(j, &p, &bottom, &top);
    reach = exit_distance(bottom, u, j->clearance_mm) + j->lever_mm * size;
    guess.x = reach * u.x;
    guess.y = reach * u.y;
    if (axes == AXES_X) guess.y = other_mm;
    else if (axes == AXES_Y) guess.x = other_mm;
    move = short_of_wedging(j, &p, newton(j, &p, target, guess, axes));
    out[0] = move.x;
    out[1] = move.y;
}

void jk_translation_move(const jk_joint *j, const double *pose, const double *offset,
                         double margin_mm, double *out) {
    pose4 p = {{pose[0], pose[1], pose[2], pose[3]}};
    vec2 off = {offset[0], offset[1]}, u, pts[2];
    double length = norm2(off), free = INFINITY;
    int i;
    if (length < EPS_MM) {
        out[0] = out[1] = 0.0;
        return;
    }
    u.x = off.x / length;
    u.y = off.y / length;
    crossings(j, &p, &pts[0], &pts[1]);
    for (i = 0; i < 2; i++) {
        double radius = py_max(j->clearance_mm - margin_mm, norm2(pts[i]));
        free = py_min(free, exit_distance(pts[i], u, radius));
    }
    length = py_min(length, free);
    out[0] = length * u.x;
    out[1] = length * u.y;
}

void jk_fd_jacobian(const jk_joint *j, const double *start, const double *move,
                    const double *x_pred, const double *steps, double *jac) {
    vec2 mv = {move[0], move[1]};
    int c, r;
    for (c = 0; c < 4; c++) {
        pose4 p;
        motion m;
        for (r = 0; r < 4; r++) p.p[r] = start[r] + (r == c ? steps[c] : 0.0);
        m = predict(j, &p, mv);
        for (r = 0; r < 4; r++) jac[4 * r + c] = (m.pose.p[r] - x_pred[r]) / steps[c];
    }
}
