/* Compiled contact law of the bolt model (twin/bolt_model.py, ContactModel): the C API
 * that bolt_model.py loads with ctypes. The Python ContactModel is the reference; tests
 * compare the two and check the Jacobian against finite differences.
 *
 * Units are SI. The generalized coordinates are those of Exudyn's Rxyz rigid-body node:
 * q = (x, y, z, a0, a1, a2) relative to the node's reference coordinates. */
#ifndef BOLT_CONTACT_H
#define BOLT_CONTACT_H

#ifdef __cplusplus
extern "C" {
#endif

#define BT_MAX_EDGES 2
#define BT_MAX_RIM 64
#define BT_ABI_VERSION 2

/* Mirrors ContactModel (same names); laid out for ctypes (twin/bolt_model.py). */
typedef struct {
    double clearance_m;
    double r_shank_m;
    double plate_z_m;
    double k_wall, c_wall;
    double k_bearing, c_bearing;
    double mu_wall, mu_bearing;
    double v_reg;
    double width_m;
    double ref[6];                 /* node reference coordinates (x, y, z, a0, a1, a2) */
    int n_edges;
    int n_rim;
    double edge_z_m[BT_MAX_EDGES];
    double rim_local[BT_MAX_RIM][2];
} bt_contact;

/* BT_ABI_VERSION: bolt_model.py refuses a library built from another layout. */
int bt_abi_version(void);

/* Contact wrench in body state (pos, rot row-major, vel, omega), world frame: out = force
 * (3), torque about the body origin (3); wall_n / bearing_n get each contact's normal
 * force (n_edges / n_rim values). Returns the number of touching contacts. */
int bt_wrench(const bt_contact *c, const double pos[3], const double rot[9],
              const double vel[3], const double omega[3], double out[6], double *wall_n,
              double *bearing_n);

/* Generalized contact force on the node's coordinates at (q, q_t): Exudyn's
 * forceUserFunction. Returns the number of touching contacts (0: out is all zeros). */
int bt_generalized_force(const bt_contact *c, const double q[6], const double q_t[6],
                         double out[6]);

/* Deepest penetration (m; negative: clear) at the hole edges (out[0]) and the bearing rim
 * (out[1]) with the node at q: the model's plausibility check after a step. */
void bt_deepest_penetration(const bt_contact *c, const double q[6], double out[2]);

/* What the model reports, with the node at (q, q_t): out = (sum of the wall normal forces,
 * sum of the bearing normal forces, deepest wall and bearing penetration). */
void bt_contact_outputs(const bt_contact *c, const double q[6], const double q_t[6],
                        double out[4]);

/* Exudyn's jacobianUserFunction: jac = -(f_q dF/dq + f_qt dF/dq_t), row-major 6x6,
 * exact (forward-mode differentiation of the same law). Returns the touching contacts. */
int bt_generalized_jacobian(const bt_contact *c, const double q[6], const double q_t[6],
                            double f_q, double f_qt, double jac[36]);

#ifdef __cplusplus
}
#endif

#endif
