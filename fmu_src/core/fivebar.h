/* fivebar.h - the five-bar math core: pure functions on small structs, shared by both FMUs.
 *
 * Layer: core (knows nothing about FMI). Conventions of design section 3: A11 = (-d/2, 0),
 * A21 = (d/2, 0), elbows A_i2 = A_i1 + l_ip u(q_i1), end effector A13 = x; angles absolute from the
 * x axis; u(a) = (cos a, sin a), n(a) = (-sin a, cos a). Full coordinates q = (q11, p1, q21, p2);
 * the paper's coordinates z = (qa, x). Matrices are row-major arrays. The Python reference is
 * plant/kinematics.py and plant/dynamics.py: same names, same formulas. */
#ifndef FIVEBAR_H
#define FIVEBAR_H

#ifdef __cplusplus
extern "C" {
#endif

#if defined(_WIN32) && defined(FB_BUILD_SHARED_CORE)
#define FB_API __declspec(dllexport)
#elif defined(FB_BUILD_SHARED_CORE)
#define FB_API __attribute__((visibility("default")))
#else
#define FB_API
#endif

/* Coulomb friction fc tanh(v / FB_FRICTION_V_EPS) [rad/s]; = plant.dynamics.FRICTION_V_EPS. */
#define FB_FRICTION_V_EPS 0.01
/* classify() tolerances, = plant.kinematics TYPE1_TOL, TYPE2_TOL, DEGENERATE_TOL, DGM_CLAMP_TOL. */
#define FB_TYPE1_TOL 1e-3
#define FB_TYPE2_TOL 1e-3
#define FB_DEGENERATE_TOL 1e-6
#define FB_DGM_CLAMP_TOL 1e-3
/* Projection onto the constraint manifold after each internal step. */
#define FB_PROJECTION_TOL 1e-14
#define FB_PROJECTION_ITER 3

typedef struct {
    double lp, ld;       /* proximal, distal length [m] */
    double m_p, c_p, I_p; /* proximal mass [kg], CoM from base joint [m], inertia about CoM [kg m^2] */
    double m_d, c_d, I_d; /* distal mass, CoM from elbow, inertia about CoM */
    double Ia;           /* rotor inertia [kg m^2] */
    double fv, fc;       /* viscous [N m s/rad], Coulomb [N m] friction */
} FbLeg;

typedef struct {
    double d;      /* base width A11-A21 [m] */
    FbLeg leg[2];
    double m_e;    /* end-effector point mass at A13 [kg] */
    double gx, gy; /* in-plane gravity [m/s^2] */
} FbParams;

/* A state in the paper's coordinates z = (qa, x) (plant.dynamics.State). */
typedef struct {
    double qa[2], x[2], dqa[2], dx[2];
} FbZState;

/* The cosines and sines of one pose's full coordinates q = (q11, p1, q21, p2), computed once per pose and shared by
 * the functions of that pose (the *_trig variants, each the function without the suffix on a precomputed pose:
 * same formulas, no libm call of its own). The angles themselves are not needed by any of them. */
typedef struct {
    double c[4], s[4]; /* cos q_j, sin q_j */
} FbTrig;

typedef enum {
    FB_OK = 0,
    FB_ERR_WORKING_MODE = 1, /* a working/assembly mode not +1 or -1 */
    FB_ERR_ON_BASE = 2,      /* pose on a base joint */
    FB_ERR_UNREACHABLE = 3,  /* pose out of a leg's reach / DGM circles do not meet */
    FB_ERR_DEGENERATE = 4,   /* elbows coincide */
    FB_ERR_SINGULAR = 5,     /* a matrix to invert is singular */
    FB_ERR_NONFINITE = 6,    /* the integration produced NaN or Inf */
    FB_ERR_MIN_STEP = 7      /* Dormand-Prince: a rejected step would fall below FB_DP54_H_MIN */
} FbStatus;

typedef enum {
    FB_REGULAR = 0, FB_TYPE1 = 1, FB_TYPE2 = 2, FB_DEGENERATE = 3
} FbConfiguration;

/* ---- kinematics (plant/kinematics.py) ---- */
FB_API void fb_base_points(const FbParams *p, double a11[2], double a21[2]);
FB_API void fb_elbows(const FbParams *p, const double qa[2], double e1[2], double e2[2]);
/* IGM: qa for pose x in working modes wm (sign(sin(p_i - q_i1))). *leg = failing leg (1, 2) or 0. */
FB_API int fb_igm(const FbParams *p, const double x[2], const int wm[2], double qa[2], int *leg);
FB_API void fb_passive_angles(const FbParams *p, const double qa[2], const double x[2], double pa[2]);
/* FbTrig of the pose (qa, x): its actuated entries by libm, then fb_trig_passive. */
FB_API void fb_trig_z(const FbParams *p, const double qa[2], const double x[2], FbTrig *t);
/* t's passive entries from its actuated ones and x: u(p_i) = (x - A_i2) / |x - A_i2| with p_i = atan2(x - A_i2)
 * (fb_passive_angles): their cosine and sine to rounding, without the calls. */
FB_API void fb_trig_passive(const FbParams *p, const double x[2], FbTrig *t);
/* fb_igm, and t's actuated entries from the IGM's own triangle: cos and sin of atan2(r) - wm acos(cb) by the
 * angle-difference formulas (no sin/cos call); fb_trig_passive completes the pose. */
FB_API int fb_igm_trig(const FbParams *p, const double x[2], const int wm[2], double qa[2], FbTrig *t, int *leg);
/* FbTrig of full coordinates q (a sin and cos per angle). */
FB_API void fb_trig_q(const double q[4], FbTrig *t);
/* DGM: intersection of circles (A12, l1d), (A22, l2d) with sign(kappa) = mode; discriminant clamp. */
FB_API int fb_dgm(const FbParams *p, const double qa[2], int mode, double x[2], int *clamped);
/* The same (kinematics.dgm with miss_tol, h2_shift): circles missing by up to miss_tol [m] meet at their closest
 * point (fb_dgm: FB_DGM_CLAMP_TOL l_min); h2_shift is subtracted from the discriminant h^2 before the clamp;
 * *h2_raw (if not NULL) is the discriminant before either. */
FB_API int fb_dgm_tol(const FbParams *p, const double qa[2], int mode, double miss_tol, double h2_shift, double x[2],
                      int *clamped, double *h2_raw);
FB_API void fb_A_r(const FbParams *p, const double qa[2], const double x[2], double Ar[4]);
/* B = -diag(l1p (x-A12).n(q11), l2p (x-A22).n(q21)): the two diagonal entries. */
FB_API void fb_B(const FbParams *p, const double qa[2], const double x[2], double B[2]);
FB_API int fb_J_inv(const FbParams *p, const double qa[2], const double x[2], double Ji[4]);
/* fb_A_r, fb_B, fb_J_inv, fb_b_vec, fb_kappa at a precomputed pose (only t's actuated angles are read). */
FB_API void fb_A_r_trig(const FbParams *p, const FbTrig *t, const double x[2], double Ar[4]);
FB_API void fb_B_trig(const FbParams *p, const FbTrig *t, const double x[2], double B[2]);
FB_API int fb_J_inv_trig(const FbParams *p, const FbTrig *t, const double x[2], double Ji[4]);
FB_API void fb_b_vec_trig(const FbParams *p, const FbTrig *t, const double x[2], const double dqa[2],
                          const double dx[2], double b[2]);
FB_API double fb_kappa_trig(const FbParams *p, const FbTrig *t, const double x[2]);
/* b = A_r' x' + B' qa' (eq. 11): A_r x'' + B qa'' + b = 0. */
FB_API void fb_b_vec(const FbParams *p, const double qa[2], const double x[2], const double dqa[2],
                     const double dx[2], double b[2]);
FB_API double fb_kappa(const FbParams *p, const double qa[2], const double x[2]);
/* t_s: unit right singular vector of A_r of least singular value, oriented along +n(p1). */
FB_API void fb_t_s(const double Ar[4], double ts[2]);
FB_API int fb_assembly_mode(const FbParams *p, const double qa[2], const double x[2]);
FB_API void fb_leg_type1_measures(const FbParams *p, const double qa[2], const double x[2], double s[2]);
FB_API int fb_classify(const FbParams *p, const double qa[2], const double x[2]);
FB_API void fb_full_coordinates(const FbParams *p, const double qa[2], const double x[2], double q[4]);
FB_API void fb_end_effector(const FbParams *p, const double q[4], double x[2]);
FB_API void fb_end_effector_velocity(const FbParams *p, const double q[4], const double dq[4], double dx[2]);
FB_API void fb_end_effector_trig(const FbParams *p, const FbTrig *t, double x[2]);
FB_API void fb_end_effector_velocity_trig(const FbParams *p, const FbTrig *t, const double dq[4], double dx[2]);

/* ---- full-coordinate dynamics (plant/dynamics.py) ---- */
FB_API void fb_mass_matrix(const FbParams *p, const double q[4], double M[16]);
FB_API void fb_gravity_force(const FbParams *p, const double q[4], double g[4]);
FB_API void fb_bias(const FbParams *p, const double q[4], const double dq[4], double c[4]);
FB_API void fb_friction(const FbParams *p, const double dqa[2], double f[2]);
/* fb_mass_matrix, fb_bias at a precomputed pose (cos(a - b), sin(a - b) by the angle-difference formulas). */
FB_API void fb_mass_matrix_trig(const FbParams *p, const FbTrig *t, double M[16]);
FB_API void fb_bias_trig(const FbParams *p, const FbTrig *t, const double dq[4], double c[4]);
FB_API void fb_constraint(const FbParams *p, const double q[4], double phi[2]);
FB_API void fb_constraint_trig(const FbParams *p, const FbTrig *t, double phi[2]);
FB_API void fb_constraint_jacobian(const FbParams *p, const double q[4], double Pq[8]);
FB_API void fb_gamma(const FbParams *p, const double q[4], const double dq[4], double g[2]);
/* [M -Phi_q^T; Phi_q 0][q''; mu] = [S tau + tau_f - c; gamma] (6x6 LU, partial pivoting). */
FB_API int fb_forward_dynamics(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                               int with_friction, double ddq[4], double mu[2]);
/* q'' of the same DAE with friction, by the Schur complement on the block-diagonal M (fb_integrate's inner
 * step), and its response to the actuated torques, dddq[2 j + i] = d q''_j / d tau_i (q'' is affine in tau). */
FB_API int fb_accel_torque_response(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                                    double ddq[4], double dddq[8]);
FB_API int fb_accel_torque_response_trig(const FbParams *p, const FbTrig *t, const double dq[4],
                                         const double tau[2], double ddq[4], double dddq[8]);
FB_API double fb_potential_energy(const FbParams *p, const double q[4]);
FB_API double fb_energy(const FbParams *p, const double q[4], const double dq[4]);
FB_API double fb_potential_energy_trig(const FbParams *p, const FbTrig *t);
FB_API double fb_energy_trig(const FbParams *p, const FbTrig *t, const double dq[4]);
/* Project (q, dq) onto Phi = 0, Phi_q dq = 0 (Newton, then velocity projection). */
FB_API int fb_project(const FbParams *p, double q[4], double dq[4]);
/* One communication step of size H: n = ceil(H/h_max - 1e-12) RK4 substeps of H/n, tau held, each
 * followed by fb_project. */
FB_API int fb_integrate(const FbParams *p, double q[4], double dq[4], const double tau[2], double H,
                        double h_max);
/* One communication step of size H by Dormand-Prince 5(4) with error control: steps of at most h_max,
 * accepted when the embedded error is <= tol (1 + |y_i|) in every component of y = (q, dq), each followed
 * by fb_project. *h_next (in/out, may be NULL; <= 0: start at h_max) carries the step size over to the next
 * call; *n_steps (may be NULL) receives the number of steps tried, rejected ones included. A step rejected
 * below FB_DP54_H_MIN fails with FB_ERR_MIN_STEP (the state, q, dq and *h_next, untouched: a caller may retry
 * over a shorter span); *h_next is written only on success. */
#define FB_DP54_H_MIN 1e-12
FB_API int fb_integrate_dp54(const FbParams *p, double q[4], double dq[4], const double tau[2], double H,
                             double h_max, double tol, double *h_next, long *n_steps);

/* ---- the paper's z = (qa, x) quantities (plant/dynamics.py) ---- */
FB_API void fb_passive_map(const FbParams *p, const FbZState *s, double Jz[16], double vp[4]);
/* The same at s's precomputed pose t (fb_trig_z or fb_igm_trig + fb_trig_passive). */
FB_API void fb_passive_map_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Jz[16], double vp[4]);
/* [w_b; w_d] = M_z z'' + c_z (eq. 10 with cross blocks); friction in the w_b rows. */
FB_API void fb_z_dynamics(const FbParams *p, const FbZState *s, double Mz[16], double cz[4]);
FB_API void fb_z_dynamics_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Mz[16], double cz[4]);
/* w_b = Wb x'' + wb0, w_d = Wd x'' + wd0 after qa'' = -B^-1 (A_r x'' + b) (eq. 12). */
FB_API int fb_wbd_affine(const FbParams *p, const FbZState *s, double Wb[4], double wb0[2], double Wd[4],
                         double wd0[2], double Ar[4], double B[2]);
FB_API int fb_wbd_affine_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Wb[4], double wb0[2],
                              double Wd[4], double wd0[2], double Ar[4], double B[2]);
/* Classical IDM eq. (4): tau = w_b - B^T A_r^-T w_d. */
FB_API int fb_idm_eq4(const FbParams *p, const FbZState *s, const double ddx[2], double tau[2]);
FB_API double fb_singular_weight(double kappa, double eps_sing);
/* Eq. (9) itself is the controller's (ctrl_solve_projected, fmu_src/controller/laws.c): the plant does not
 * need it. */

#ifdef __cplusplus
}
#endif
#endif /* FIVEBAR_H */
