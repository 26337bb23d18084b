// Compiled contact law of the bolt model: line by line the Python reference
// (twin/bolt_model.py, ContactModel.wrench and BoltModel's generalized force), written once
// as a template over the scalar type. With `double` it is the force Exudyn's Newton
// iteration evaluates; with the forward-mode dual number `Dual<6>` the same code yields the
// exact Jacobian (no finite-difference step to choose, no 13 extra evaluations).
#include "bolt_contact.h"

#include <cmath>

namespace {

// ----------------------------------------------------------------------------- dual numbers

// Value and its derivatives along N seed directions.
template <int N>
struct Dual {
    double v;
    double d[N];
    Dual(double x = 0.0) : v(x) {  // NOLINT: implicit, so constants mix with duals
        for (int i = 0; i < N; ++i) d[i] = 0.0;
    }
};

template <int N>
Dual<N> operator+(const Dual<N>& a, const Dual<N>& b) {
    Dual<N> r(a.v + b.v);
    for (int i = 0; i < N; ++i) r.d[i] = a.d[i] + b.d[i];
    return r;
}
template <int N>
Dual<N> operator-(const Dual<N>& a, const Dual<N>& b) {
    Dual<N> r(a.v - b.v);
    for (int i = 0; i < N; ++i) r.d[i] = a.d[i] - b.d[i];
    return r;
}
template <int N>
Dual<N> operator-(const Dual<N>& a) {
    Dual<N> r(-a.v);
    for (int i = 0; i < N; ++i) r.d[i] = -a.d[i];
    return r;
}
template <int N>
Dual<N> operator*(const Dual<N>& a, const Dual<N>& b) {
    Dual<N> r(a.v * b.v);
    for (int i = 0; i < N; ++i) r.d[i] = a.d[i] * b.v + a.v * b.d[i];
    return r;
}
template <int N>
Dual<N> operator/(const Dual<N>& a, const Dual<N>& b) {
    Dual<N> r(a.v / b.v);
    const double inv = 1.0 / b.v;
    for (int i = 0; i < N; ++i) r.d[i] = (a.d[i] - r.v * b.d[i]) * inv;
    return r;
}
// Mixed with a constant (exact: no derivative terms of the constant).
template <int N>
Dual<N> operator+(const Dual<N>& a, double b) {
    Dual<N> r = a;
    r.v += b;
    return r;
}
template <int N>
Dual<N> operator+(double a, const Dual<N>& b) { return b + a; }
template <int N>
Dual<N> operator-(const Dual<N>& a, double b) { return a + (-b); }
template <int N>
Dual<N> operator-(double a, const Dual<N>& b) { return -b + a; }
template <int N>
Dual<N> operator*(const Dual<N>& a, double b) {
    Dual<N> r(a.v * b);
    for (int i = 0; i < N; ++i) r.d[i] = a.d[i] * b;
    return r;
}
template <int N>
Dual<N> operator*(double a, const Dual<N>& b) {
    Dual<N> r(a * b.v);
    for (int i = 0; i < N; ++i) r.d[i] = a * b.d[i];
    return r;
}
template <int N>
Dual<N> operator/(const Dual<N>& a, double b) {
    Dual<N> r(a.v / b);
    for (int i = 0; i < N; ++i) r.d[i] = a.d[i] / b;
    return r;
}

template <int N>
Dual<N> chain(const Dual<N>& a, double value, double slope) {
    Dual<N> r(value);
    for (int i = 0; i < N; ++i) r.d[i] = slope * a.d[i];
    return r;
}
template <int N>
Dual<N> sqrt(const Dual<N>& a) {
    const double s = std::sqrt(a.v);
    return chain(a, s, 0.5 / s);
}
template <int N>
Dual<N> sin(const Dual<N>& a) { return chain(a, std::sin(a.v), std::cos(a.v)); }
template <int N>
Dual<N> cos(const Dual<N>& a) { return chain(a, std::cos(a.v), -std::sin(a.v)); }
template <int N>
Dual<N> hypot(const Dual<N>& x, const Dual<N>& y) {
    const double h = std::hypot(x.v, y.v);
    Dual<N> r(h);
    for (int i = 0; i < N; ++i) r.d[i] = (x.v * x.d[i] + y.v * y.d[i]) / h;
    return r;
}

inline double value(double x) { return x; }
template <int N>
double value(const Dual<N>& x) { return x.v; }
using std::cos;
using std::hypot;
using std::sin;
using std::sqrt;

// ----------------------------------------------------------------------------- the law

// C1-smooth penalty depth: quadratic over the first `width` of overlap, then linear.
template <class T>
T penalty(const T& delta, double width) {
    return value(delta) < width ? delta * delta / (2.0 * width) : delta - 0.5 * width;
}

// Normal force: penalty plus damping ramped in over the smoothing width, never pulling.
template <class T>
T normal(const bt_contact& c, const T& delta, const T& delta_dot, double k, double damp) {
    const double w = c.width_m;
    const T ramp = value(delta) / w < 1.0 ? delta / w : T(1.0);
    const T fn = k * penalty(delta, w) + damp * ramp * delta_dot;
    return value(fn) > 0.0 ? fn : T(0.0);
}

// Contact force (f) and moment about the body origin (t) in world coordinates.
template <class T>
int wrench(const bt_contact& c, const T p[3], const T rot[3][3], const T v[3], const T w[3],
           T f[3], T t[3], double* wall_n, double* bearing_n) {
    for (int i = 0; i < 3; ++i) f[i] = t[i] = T(0.0);
    auto add = [&](const T& rx, const T& ry, const T& rz, const T& gx, const T& gy,
                   const T& gz) {
        f[0] = f[0] + gx;
        f[1] = f[1] + gy;
        f[2] = f[2] + gz;
        t[0] = t[0] + (ry * gz - rz * gy);
        t[1] = t[1] + (rz * gx - rx * gz);
        t[2] = t[2] + (rx * gy - ry * gx);
    };
    int touching = 0;
    const double v_reg2 = c.v_reg * c.v_reg;

    // Hole edges: where the shank axis crosses each edge's height.
    for (int e = 0; e < c.n_edges; ++e) {
        const double z_e = c.edge_z_m[e];
        const T s = (z_e - p[2]) / rot[2][2];
        const T ex = p[0] + s * rot[0][2], ey = p[1] + s * rot[1][2];  // axis point
        const T delta = hypot(ex, ey) - c.clearance_m;
        if (value(delta) <= 0.0) {
            if (wall_n) wall_n[e] = 0.0;
            continue;
        }
        ++touching;
        const T rad = delta + c.clearance_m;
        const T ux = ex / rad, uy = ey / rad;
        const T rx = ex + c.r_shank_m * ux - p[0], ry = ey + c.r_shank_m * uy - p[1];
        const T rz = z_e - p[2];
        const T qx = v[0] + w[1] * rz - w[2] * ry, qy = v[1] + w[2] * rx - w[0] * rz,
                qz = v[2] + w[0] * ry - w[1] * rx;
        const T v_n = qx * ux + qy * uy;
        const T fn = normal(c, delta, v_n, c.k_wall, c.c_wall);
        const T sx = qx - v_n * ux, sy = qy - v_n * uy, sz = qz;
        const T mu = c.mu_wall * fn / sqrt(sx * sx + sy * sy + sz * sz + v_reg2);
        add(rx, ry, rz, -fn * ux - mu * sx, -fn * uy - mu * sy, -mu * sz);
        if (wall_n) wall_n[e] = value(fn);
    }

    // Bearing face: rim points (body coordinates) against the plate's top face.
    for (int i = 0; i < c.n_rim; ++i) {
        const double bx = c.rim_local[i][0], by = c.rim_local[i][1];
        const T delta = c.plate_z_m - (p[2] + rot[2][0] * bx + rot[2][1] * by);
        if (value(delta) <= 0.0) {
            if (bearing_n) bearing_n[i] = 0.0;
            continue;
        }
        ++touching;
        const T rx = rot[0][0] * bx + rot[0][1] * by;
        const T ry = rot[1][0] * bx + rot[1][1] * by;
        const T rz = rot[2][0] * bx + rot[2][1] * by;
        const T qx = v[0] + w[1] * rz - w[2] * ry, qy = v[1] + w[2] * rx - w[0] * rz,
                qz = v[2] + w[0] * ry - w[1] * rx;
        const T fn = normal(c, delta, -qz, c.k_bearing, c.c_bearing);
        const T mu = c.mu_bearing * fn / sqrt(qx * qx + qy * qy + v_reg2);
        add(rx, ry, rz, -mu * qx, -mu * qy, fn);
        if (bearing_n) bearing_n[i] = value(fn);
    }
    return touching;
}

// Rotation matrix and angular-velocity matrix G (omega = G d(angles)/dt) of the Tait-Bryan
// angles Rx(a0) Ry(a1) Rz(a2), Exudyn's Rxyz node.
template <class T>
void rot_xyz_and_g(const T& a0, const T& a1, const T& a2, T rot[3][3], T g[3][3]) {
    const T c0 = cos(a0), c1 = cos(a1), c2 = cos(a2);
    const T s0 = sin(a0), s1 = sin(a1), s2 = sin(a2);
    const T r[3][3] = {{c1 * c2, -c1 * s2, s1},
                       {c0 * s2 + s0 * s1 * c2, c0 * c2 - s0 * s1 * s2, -s0 * c1},
                       {s0 * s2 - c0 * s1 * c2, s0 * c2 + c0 * s1 * s2, c0 * c1}};
    const T gm[3][3] = {{T(1.0), T(0.0), s1}, {T(0.0), c0, -s0 * c1}, {T(0.0), s0, c0 * c1}};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            rot[i][j] = r[i][j];
            g[i][j] = gm[i][j];
        }
}

// Generalized force on the Rxyz node's coordinates: (force, G^T torque).
template <class T>
int generalized(const bt_contact& c, const T q[6], const T q_t[6], T out[6]) {
    T rot[3][3], g[3][3];
    rot_xyz_and_g(c.ref[3] + q[3], c.ref[4] + q[4], c.ref[5] + q[5], rot, g);
    T omega[3];
    for (int i = 0; i < 3; ++i)
        omega[i] = g[i][0] * q_t[3] + g[i][1] * q_t[4] + g[i][2] * q_t[5];
    const T pos[3] = {c.ref[0] + q[0], c.ref[1] + q[1], c.ref[2] + q[2]};
    const T vel[3] = {q_t[0], q_t[1], q_t[2]};
    T f[3], t[3];
    const int touching = wrench(c, pos, rot, vel, omega, f, t, nullptr, nullptr);
    for (int i = 0; i < 3; ++i) out[i] = f[i];
    for (int j = 0; j < 3; ++j) out[3 + j] = g[0][j] * t[0] + g[1][j] * t[1] + g[2][j] * t[2];
    return touching;
}

}  // namespace

extern "C" {

__attribute__((visibility("default"))) int bt_abi_version(void) { return BT_ABI_VERSION; }

__attribute__((visibility("default"))) int bt_wrench(const bt_contact* c, const double pos[3],
                                                     const double rot[9], const double vel[3],
                                                     const double omega[3], double out[6],
                                                     double* wall_n, double* bearing_n) {
    const double r[3][3] = {{rot[0], rot[1], rot[2]}, {rot[3], rot[4], rot[5]},
                            {rot[6], rot[7], rot[8]}};
    return wrench(*c, pos, r, vel, omega, out, out + 3, wall_n, bearing_n);
}

__attribute__((visibility("default"))) int bt_generalized_force(const bt_contact* c,
                                                                const double q[6],
                                                                const double q_t[6],
                                                                double out[6]) {
    return generalized(*c, q, q_t, out);
}

__attribute__((visibility("default"))) void bt_contact_outputs(const bt_contact* c,
                                                               const double q[6],
                                                               const double q_t[6],
                                                               double out[4]) {
    double rot[3][3], g[3][3], omega[3];
    rot_xyz_and_g(c->ref[3] + q[3], c->ref[4] + q[4], c->ref[5] + q[5], rot, g);
    for (int i = 0; i < 3; ++i)
        omega[i] = g[i][0] * q_t[3] + g[i][1] * q_t[4] + g[i][2] * q_t[5];
    const double pos[3] = {c->ref[0] + q[0], c->ref[1] + q[1], c->ref[2] + q[2]};
    double f[3], t[3], wall_n[BT_MAX_EDGES], bearing_n[BT_MAX_RIM];
    wrench(*c, pos, rot, q_t, omega, f, t, wall_n, bearing_n);
    out[0] = out[1] = 0.0;
    for (int e = 0; e < c->n_edges; ++e) out[0] += wall_n[e];
    for (int i = 0; i < c->n_rim; ++i) out[1] += bearing_n[i];
    bt_deepest_penetration(c, q, out + 2);
}

__attribute__((visibility("default"))) void bt_deepest_penetration(const bt_contact* c,
                                                                   const double q[6],
                                                                   double out[2]) {
    double rot[3][3], g[3][3];
    rot_xyz_and_g(c->ref[3] + q[3], c->ref[4] + q[4], c->ref[5] + q[5], rot, g);
    const double px = c->ref[0] + q[0], py = c->ref[1] + q[1], pz = c->ref[2] + q[2];
    out[0] = out[1] = -INFINITY;
    for (int e = 0; e < c->n_edges; ++e) {
        const double s = (c->edge_z_m[e] - pz) / rot[2][2];
        const double pen = std::hypot(px + s * rot[0][2], py + s * rot[1][2]) - c->clearance_m;
        out[0] = pen > out[0] ? pen : out[0];
    }
    for (int i = 0; i < c->n_rim; ++i) {
        const double bx = c->rim_local[i][0], by = c->rim_local[i][1];
        const double pen = c->plate_z_m - (pz + rot[2][0] * bx + rot[2][1] * by);
        out[1] = pen > out[1] ? pen : out[1];
    }
}

__attribute__((visibility("default"))) int bt_generalized_jacobian(const bt_contact* c,
                                                                   const double q[6],
                                                                   const double q_t[6],
                                                                   double f_q, double f_qt,
                                                                   double jac[36]) {
    // Seed column i with the direction (f_q e_i, f_qt e_i): its derivative is exactly
    // f_q dF/dq_i + f_qt dF/dq_t_i, the combination Exudyn's Newton matrix needs.
    using D = Dual<6>;
    D qd[6], vd[6], out[6];
    for (int i = 0; i < 6; ++i) {
        qd[i] = D(q[i]);
        qd[i].d[i] = f_q;
        vd[i] = D(q_t[i]);
        vd[i].d[i] = f_qt;
    }
    const int touching = generalized(*c, qd, vd, out);
    for (int r = 0; r < 6; ++r)
        for (int i = 0; i < 6; ++i) jac[6 * r + i] = -out[r].d[i];
    return touching;
}

}  // extern "C"
