/* Fused rollouts of oblique decision trees on the registry's six classic-control envs: each episode
 * runs start to finish in a C loop (observe, route through the tree, step the dynamics), with no
 * per-step Python or tensor dispatch. Built and loaded by rollout.py; the reference is the batched
 * torch envs (torchrl_trees/envs/classic_control.py, swingup.py), whose step each function below
 * copies expression by expression: the same float64 operations in the same order, the same
 * float32 roundings (F32), the same constants. The torch envs in turn copy gymnasium's step.
 *
 * What can differ from the torch envs: sin and cos (libm's here, torch's vectorised ones there:
 * both within an ulp, not always the same ulp) and the tree's projection w.x (computed here in
 * float64 from the float32 weights and observation, exact up to the final rounding; torch sums in
 * float32 in a BLAS-chosen order). So an episode can leave the torch env's float64 trajectory by
 * an ulp and, in a chaotic env, end differently; the tests bound how often.
 *
 * Episodes are independent: env i's result depends only on its initial state and its tree, never
 * on which thread runs it or on the other envs of the call. Each call runs in the default
 * floating-point environment (round to nearest), whatever the caller's thread had set. */
#include <fenv.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#if !defined(FLT_EVAL_METHOD) && defined(__FLT_EVAL_METHOD__)
#define FLT_EVAL_METHOD __FLT_EVAL_METHOD__
#endif
#if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD != 0
#error "the rollout kernel needs FLT_EVAL_METHOD == 0 (double arithmetic in double: SSE2, a 64-bit target)"
#endif

int rollout_abi_version(void) { return 3; }

/* The env ids (each torch env names its own: BatchedEnv.native_id) */
enum { ACROBOT, CARTPOLE, CARTPOLE_SWINGUP, MOUNTAINCAR, MOUNTAINCAR_CONTINUOUS, PENDULUM, N_ENVS };
enum { OK = 0, BAD_ARGUMENT = 2 };
enum { MAX_STATE = 4, MAX_OBS = 6 }; /* the rollout's buffers */

/* What the kernel implements: rollout.py checks each env against its torch env when it loads the
 * library (name, BatchedEnv.state_dim, the registry's observation_dim and action type). */
static const struct { const char *name; int state_dim, obs_dim, continuous; } ENVS[N_ENVS] = {
    [ACROBOT] = {"acrobot", 4, 6, 0}, [CARTPOLE] = {"cartpole", 4, 4, 0},
    [CARTPOLE_SWINGUP] = {"cartpole_swingup", 4, 5, 0}, [MOUNTAINCAR] = {"mountaincar", 2, 2, 0},
    [MOUNTAINCAR_CONTINUOUS] = {"mountaincar_continuous", 2, 2, 1}, [PENDULUM] = {"pendulum", 2, 3, 1},
};

/* Env `env`'s registry name, with its state and observation dims and whether its actions are
 * float32 values (else int64 indices); NULL past the last env. */
const char *rollout_env(int env, int *state_dim, int *obs_dim, int *continuous) {
    if (env < 0 || env >= N_ENVS) return NULL;
    *state_dim = ENVS[env].state_dim, *obs_dim = ENVS[env].obs_dim, *continuous = ENVS[env].continuous;
    return ENVS[env].name;
}

/* round a double to the nearest float32, kept as a double (the torch envs' f32) */
static inline double F32(double x) { return (double)(float)x; }

static const double PI = 3.14159265358979323846;

/* ------------------------------------------------------------------ CartPole-v1 */
static void cartpole_step(double *s, int64_t action, double *reward, int *terminated) {
    const double gravity = 9.8, masscart = 1.0, masspole = 0.1, length = 0.5, force_mag = 10.0,
                 tau = 0.02, x_threshold = 2.4;
    const double total_mass = masspole + masscart;
    const double polemass_length = masspole * length;
    const double theta_threshold = 12 * 2 * PI / 360;
    double x = s[0], x_dot = s[1], theta = s[2], theta_dot = s[3];
    const double force = action == 1 ? force_mag : -force_mag;
    const double costheta = cos(theta), sintheta = sin(theta);
    const double temp = (force + polemass_length * (theta_dot * theta_dot) * sintheta) / total_mass;
    const double thetaacc = (gravity * sintheta - costheta * temp) /
                            (length * (4.0 / 3.0 - masspole * (costheta * costheta) / total_mass));
    const double xacc = temp - polemass_length * thetaacc * costheta / total_mass;
    x = x + tau * x_dot;
    x_dot = x_dot + tau * xacc;
    theta = theta + tau * theta_dot;
    theta_dot = theta_dot + tau * thetaacc;
    *terminated = x < -x_threshold || x > x_threshold || theta < -theta_threshold || theta > theta_threshold;
    *reward = 1.0;
    s[0] = x, s[1] = x_dot, s[2] = theta, s[3] = theta_dot;
}

static void cartpole_observe(const double *s, float *obs) {
    for (int i = 0; i < 4; i++) obs[i] = (float)s[i];
}

/* ------------------------------------------------------------------ Pendulum-v1 */
static void pendulum_step(double *s, float action, double *reward, int *terminated) {
    const double g = 10.0, m = 1.0, l = 1.0, dt = 0.05, max_speed = 8;
    const double th = s[0], thdot = s[1];
    const float u32 = action < -2.0f ? -2.0f : (action > 2.0f ? 2.0f : action); /* clamp(-2, 2) */
    const double u = (double)u32;
    const double u_cost = F32((double)0.001f * F32(u * u));
    double norm = fmod(th + PI, 2 * PI); /* torch.remainder(th + pi, 2 pi) - pi */
    if (norm != 0 && (norm < 0) != (2 * PI < 0)) norm += 2 * PI;
    norm -= PI;
    const double costs = norm * norm + 0.1 * (thdot * thdot) + u_cost;
    double newthdot = thdot + (3 * g / (2 * l) * sin(th) + F32(3.0 / (m * (l * l)) * u)) * dt;
    newthdot = newthdot < -max_speed ? -max_speed : (newthdot > max_speed ? max_speed : newthdot);
    const double newth = th + newthdot * dt;
    *terminated = 0;
    *reward = -costs;
    s[0] = newth, s[1] = newthdot;
}

static void pendulum_observe(const double *s, float *obs) {
    obs[0] = (float)cos(s[0]), obs[1] = (float)sin(s[0]), obs[2] = (float)s[1];
}

/* ------------------------------------------------------------------ MountainCar-v0 */
static inline double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void mountaincar_step(double *s, int64_t action, double *reward, int *terminated) {
    const double force = 0.001, gravity = 0.0025, max_speed = 0.07, min_position = -1.2,
                 max_position = 0.6, goal_position = 0.5, goal_velocity = 0;
    double position = s[0], velocity = s[1];
    velocity = velocity + ((double)(action - 1) * force + cos(3 * position) * (-gravity));
    velocity = clamp(velocity, -max_speed, max_speed);
    position = clamp(position + velocity, min_position, max_position);
    if (position == min_position && velocity < 0) velocity = 0.0;
    *terminated = position >= goal_position && velocity >= goal_velocity;
    *reward = -1.0;
    s[0] = position, s[1] = velocity;
}

static void track_observe(const double *s, float *obs) { obs[0] = (float)s[0], obs[1] = (float)s[1]; }

/* ------------------------------------------------------------------ MountainCarContinuous-v0 */
/* gymnasium's step on a float64 reset state (fresh) or, afterwards, on a float32 state: with a
 * float32 state numpy rounds every result (R) and compares with float32 constants (C). */
static void mountaincar_continuous_step(double *s, float action, int fresh, double *reward, int *terminated) {
    const double min_action = -1.0, max_action = 1.0, power = 0.0015, max_speed = 0.07,
                 min_position = -1.2, max_position = 0.6, goal_position = 0.45, goal_velocity = 0;
#define R(x) (fresh ? (x) : F32(x))
#define C(x) (fresh ? (x) : (double)(float)(x))
    const double a = (double)action;
    double position = s[0], velocity = s[1];
    const int clipped = a < min_action || a > max_action;
    const double force = clamp(a, min_action, max_action);
    const double cos_term = 0.0025 * cos(R(3 * position));
    const double inc = clipped ? force * power - cos_term
                               : F32(F32(force * (double)(float)power) - F32(cos_term));
    velocity = R(velocity + R(inc));
    velocity = clamp(velocity, -C(max_speed), C(max_speed));
    position = clamp(R(position + velocity), C(min_position), C(max_position));
    if (position == C(min_position) && velocity < 0) velocity = 0.0;
    *terminated = position >= C(goal_position) && velocity >= goal_velocity;
    *reward = (*terminated ? 100.0 : 0.0) - a * a * 0.1;
    s[0] = F32(position), s[1] = F32(velocity);
#undef R
#undef C
}

/* ------------------------------------------------------------------ Acrobot-v1 ("book" dynamics, RK4) */
static void acrobot_dsdt(const double *y, double torque, double *out) {
    const double m1 = 1.0, m2 = 1.0, l1 = 1.0, lc1 = 0.5, lc2 = 0.5, I1 = 1.0, I2 = 1.0, g = 9.8;
    const double theta1 = y[0], theta2 = y[1], dtheta1 = y[2], dtheta2 = y[3];
    const double cos2 = cos(theta2), sin2 = sin(theta2);
    const double d1 = m1 * (lc1 * lc1) + m2 * ((l1 * l1) + (lc2 * lc2) + 2 * l1 * lc2 * cos2) + I1 + I2;
    const double d2 = m2 * ((lc2 * lc2) + l1 * lc2 * cos2) + I2;
    const double phi2 = m2 * lc2 * g * cos(theta1 + theta2 - PI / 2.0);
    const double phi1 = -m2 * l1 * lc2 * (dtheta2 * dtheta2) * sin2
                        - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
                        + (m1 * lc1 + m2 * l1) * g * cos(theta1 - PI / 2) + phi2;
    const double ddtheta2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * (dtheta1 * dtheta1) * sin2 - phi2) /
                            (m2 * (lc2 * lc2) + I2 - (d2 * d2) / d1);
    const double ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    out[0] = dtheta1, out[1] = dtheta2, out[2] = ddtheta1, out[3] = ddtheta2;
}

static void acrobot_step(double *s, int64_t action, double *reward, int *terminated) {
    const double torque = (double)(action - 1); /* AVAIL_TORQUE = [-1.0, 0.0, +1] */
    const double dt = 0.2 - 0, dt2 = dt / 2.0, max_vel_1 = 4 * PI, max_vel_2 = 9 * PI;
    double k1[4], k2[4], k3[4], k4[4], y[4];
    acrobot_dsdt(s, torque, k1);
    for (int i = 0; i < 4; i++) y[i] = s[i] + dt2 * k1[i];
    acrobot_dsdt(y, torque, k2);
    for (int i = 0; i < 4; i++) y[i] = s[i] + dt2 * k2[i];
    acrobot_dsdt(y, torque, k3);
    for (int i = 0; i < 4; i++) y[i] = s[i] + dt * k3[i];
    acrobot_dsdt(y, torque, k4);
    double ns[4];
    for (int i = 0; i < 4; i++) ns[i] = s[i] + dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    const double diff = PI - (-PI);
    for (int i = 0; i < 2; i++) { /* wrap(x, -pi, pi) */
        while (ns[i] > PI) ns[i] = ns[i] - diff;
        while (ns[i] < -PI) ns[i] = ns[i] + diff;
    }
    ns[2] = clamp(ns[2], -max_vel_1, max_vel_1);
    ns[3] = clamp(ns[3], -max_vel_2, max_vel_2);
    *terminated = -cos(ns[0]) - cos(ns[1] + ns[0]) > 1.0;
    *reward = *terminated ? 0.0 : -1.0;
    memcpy(s, ns, sizeof ns);
}

static void acrobot_observe(const double *s, float *obs) {
    obs[0] = (float)cos(s[0]), obs[1] = (float)sin(s[0]), obs[2] = (float)cos(s[1]);
    obs[3] = (float)sin(s[1]), obs[4] = (float)s[2], obs[5] = (float)s[3];
}

/* ------------------------------------------------------------------ CartPole-SwingUp-v1 */
static void swingup_step(double *s, int64_t action, double *reward, int *terminated) {
    const double gravity = 9.82, mass_cart = 0.5, m_p = 0.5, l_ = 0.6, b = 0.1, force_mag = 10.0,
                 dt = 0.01, x_threshold = 2.4;
    const double total = mass_cart + m_p;
    double x = s[0], x_dot = s[1], theta = s[2], theta_dot = s[3];
    const double force = (double)(action - 1) * force_mag; /* forces = (-10, 0, 10) */
    const double sn = sin(theta), cs = cos(theta);
    const double x_acc = (-2 * m_p * l_ * (theta_dot * theta_dot) * sn + 3 * m_p * gravity * sn * cs
                          + 4 * force - 4 * b * x_dot) / (4 * total - 3 * m_p * (cs * cs));
    const double theta_acc = (-3 * m_p * l_ * (theta_dot * theta_dot) * sn * cs + 6 * total * gravity * sn
                              + 6 * (force - b * x_dot) * cs) / (4 * l_ * total - 3 * m_p * l_ * (cs * cs));
    x = x + dt * x_dot;
    theta = theta + dt * theta_dot;
    x_dot = x_dot + dt * x_acc;
    theta_dot = theta_dot + dt * theta_acc;
    *reward = (1.0 + cos(theta)) / 2.0;
    *terminated = fabs(x) > x_threshold;
    s[0] = x, s[1] = x_dot, s[2] = theta, s[3] = theta_dot;
}

static void swingup_observe(const double *s, float *obs) {
    obs[0] = (float)s[0], obs[1] = (float)s[1], obs[2] = (float)cos(s[2]);
    obs[3] = (float)sin(s[2]), obs[4] = (float)s[3];
}

/* ------------------------------------------------------------------ the rollout */
static void observe(int env, const double *s, float *obs) {
    switch (env) {
        case ACROBOT: acrobot_observe(s, obs); break;
        case CARTPOLE: cartpole_observe(s, obs); break;
        case CARTPOLE_SWINGUP: swingup_observe(s, obs); break;
        case MOUNTAINCAR: case MOUNTAINCAR_CONTINUOUS: track_observe(s, obs); break;
        default: pendulum_observe(s, obs); break;
    }
}

/* one step of env `env` under action index a (discrete envs) or value u (continuous envs) */
static inline void step(int env, double *s, int64_t a, float u, int fresh, double *reward, int *terminated) {
    switch (env) {
        case ACROBOT: acrobot_step(s, a, reward, terminated); break;
        case CARTPOLE: cartpole_step(s, a, reward, terminated); break;
        case CARTPOLE_SWINGUP: swingup_step(s, a, reward, terminated); break;
        case MOUNTAINCAR: mountaincar_step(s, a, reward, terminated); break;
        case MOUNTAINCAR_CONTINUOUS: mountaincar_continuous_step(s, u, fresh, reward, terminated); break;
        default: pendulum_step(s, u, reward, terminated); break;
    }
}

/* leaf of the complete tree (nodes breadth-first, right iff w.x > t) that x reaches */
static inline int64_t leaf_of(const float *w, const float *t, int64_t n_nodes, int64_t dim, const float *x) {
    int64_t node = 0;
    while (node < n_nodes) {
        const float *wn = w + node * dim;
        double p = 0.0;
        for (int64_t d = 0; d < dim; d++) p += (double)wn[d] * (double)x[d];
        node = 2 * node + 1 + (p > (double)t[node]);
    }
    return node - n_nodes;
}

/* Run episodes [begin, end) of n = T x E, each from init[i] ([n, state_dim] float64) to its end
 * (terminated, or truncated after max_steps), env i acting with tree i / episodes. A tree is
 * weight [T, 2^depth - 1, dim], threshold [T, 2^depth - 1] (float32) and the action of each leaf:
 * leaf_index [T, 2^depth] (discrete envs) or leaf_value [T, 2^depth] float32 (continuous envs,
 * one action dimension). Writes returns[i] (float64, rewards summed in step order), lengths[i] and,
 * when obs is not NULL, the observations the tree acted on: to obs[i, 0:lengths[i], :]
 * ([n, max_steps, obs_dim] float32) or, given the first row of each episode (obs_rows [n], from a
 * run's lengths), to obs[obs_rows[i] + t, :]. Returns 0, or 2 for invalid arguments. */
int tree_rollout(int env, int64_t begin, int64_t end, int64_t episodes, const double *init,
                 int64_t max_steps, int64_t depth, const float *weight, const float *threshold,
                 const int64_t *leaf_index, const float *leaf_value, double *returns, int64_t *lengths,
                 float *obs, const int64_t *obs_rows) {
    if (env < 0 || env >= N_ENVS || begin < 0 || end < begin || episodes < 1 || max_steps < 1 ||
        depth < 1 || depth > 30)
        return BAD_ARGUMENT;
    const int continuous = ENVS[env].continuous;
    if (continuous ? leaf_value == NULL : leaf_index == NULL) return BAD_ARGUMENT;
    const int64_t sdim = ENVS[env].state_dim, dim = ENVS[env].obs_dim;
    const int64_t n_nodes = ((int64_t)1 << depth) - 1, n_leaves = n_nodes + 1;
    fenv_t fp;
    fegetenv(&fp);
    fesetenv(FE_DFL_ENV);
    for (int64_t i = begin; i < end; i++) {
        const int64_t tree = i / episodes;
        const float *w = weight + tree * n_nodes * dim, *t = threshold + tree * n_nodes;
        double s[MAX_STATE];
        float x[MAX_OBS];
        memcpy(s, init + i * sdim, (size_t)sdim * sizeof(double));
        observe(env, s, x);
        double ret = 0.0;
        int64_t len = 0;
        int fresh = 1, done = 0;
        while (!done) {
            if (obs) {
                const int64_t row = (obs_rows ? obs_rows[i] : i * max_steps) + len;
                memcpy(obs + row * dim, x, (size_t)dim * sizeof(float));
            }
            const int64_t leaf = leaf_of(w, t, n_nodes, dim, x);
            double reward;
            int terminated;
            step(env, s, continuous ? 0 : leaf_index[tree * n_leaves + leaf],
                 continuous ? leaf_value[tree * n_leaves + leaf] : 0.0f, fresh, &reward, &terminated);
            fresh = 0;
            ret += reward;
            len += 1;
            done = terminated || len >= max_steps;
            observe(env, s, x);
        }
        returns[i] = ret;
        lengths[i] = len;
    }
    fesetenv(&fp);
    return OK;
}

/* Copy each episode's lengths[i] rows of padded [n, max_steps, dim] to out, one after the other. */
void compact_rows(const float *padded, const int64_t *lengths, int64_t n, int64_t max_steps,
                  int64_t dim, float *out) {
    for (int64_t i = 0; i < n; i++) {
        memcpy(out, padded + i * max_steps * dim, (size_t)(lengths[i] * dim) * sizeof(float));
        out += lengths[i] * dim;
    }
}

/* One step of each of n states ([n, state_dim], advanced in place) under actions (int64 indices
 * for the discrete envs, float32 for the continuous ones); the dynamics tree_rollout uses, exposed
 * for the tests that compare them with the torch envs and gymnasium step by step. fresh[i] != 0
 * marks a state just reset (it matters for MountainCarContinuous). */
int env_step(int env, int64_t n, double *states, const int64_t *action_index, const float *action_value,
             const int64_t *fresh, double *rewards, int64_t *terminated, float *obs) {
    if (env < 0 || env >= N_ENVS || n < 0) return BAD_ARGUMENT;
    const int continuous = ENVS[env].continuous;
    if (continuous ? action_value == NULL : action_index == NULL) return BAD_ARGUMENT;
    const int64_t sdim = ENVS[env].state_dim, dim = ENVS[env].obs_dim;
    fenv_t fp;
    fegetenv(&fp);
    fesetenv(FE_DFL_ENV);
    for (int64_t i = 0; i < n; i++) {
        double *s = states + i * sdim;
        int term = 0;
        step(env, s, continuous ? 0 : action_index[i], continuous ? action_value[i] : 0.0f,
             fresh != NULL && fresh[i] != 0, rewards + i, &term);
        terminated[i] = term;
        observe(env, s, obs + i * dim);
    }
    fesetenv(&fp);
    return OK;
}
