/* The contact-aware joint model of twin/kinematics.py, compiled (loaded with ctypes by
 * twin/compiled_kinematics.py). twin/kinematics.py is the reference: this file follows
 * it function by function and operation by operation, so that the results are the same
 * floats (tests/twin/test_compiled_kinematics.py compares both on random poses). */
#ifndef JOINT_KINEMATICS_H
#define JOINT_KINEMATICS_H

#define JK_ABI_VERSION 1

/* JointKinematics' fields (mm). */
typedef struct {
    double clearance_mm, lever_mm, top_lever_mm, friction, saturation_mm;
} jk_joint;

/* Contact codes of jk_predict's result (bits 0-1); bit 2: wedged. */
enum { JK_NONE = 0, JK_BOTTOM = 1, JK_TOP = 2, JK_WEDGED = 4 };

int jk_abi_version(void);
/* JointKinematics.predict: pose[4] (deg, deg, mm, mm), move[2] -> out[4]; returns the
 * contact code | JK_WEDGED. */
int jk_predict(const jk_joint *j, const double *pose, const double *move, double *out);
/* JointKinematics.rotation_move; axes: 0 "xy", 1 "x", 2 "y". */
void jk_rotation_move(const jk_joint *j, const double *pose, const double *dtheta,
                      int axes, double other_mm, double *out);
/* JointKinematics.translation_move. */
void jk_translation_move(const jk_joint *j, const double *pose, const double *offset,
                         double margin_mm, double *out);
/* JointKinematics.wall_gap_mm. */
double jk_wall_gap(const jk_joint *j, const double *pose);
/* The estimator's forward-difference Jacobian (twin/estimator.py): column c is
 * (predict(start + steps[c] e_c, move) - x_pred) / steps[c]; jac[4 * r + c]. */
void jk_fd_jacobian(const jk_joint *j, const double *start, const double *move,
                    const double *x_pred, const double *steps, double *jac);

#endif
