// Time integrators of the reference engine (dt fixed), as policies of Simulation. Each owns
// the state it carries between its phases and between steps; Particles holds x, v, w, F, T.
//
// A step is: advance_to_force_time (moves x, sets the velocities the forces need, returns
// the largest squared displacement since the last neighbour-list build), the force
// evaluation at the new positions, then complete_step. force_velocities() says which
// velocities the force loop reads: `now` at the force time for the damping terms of Eqs 5
// and 6, `step_mean` averaged over the step for the Eq 4 increment (tangential.hpp).
//
// VelocityVerlet ("velocity-verlet"):
//   v(t+dt/2) = v(t) + dt/2 a(t);  x(t+dt) = x(t) + dt v(t+dt/2)
//   forces at x(t+dt) with now = v(t+dt/2) + dt/2 a(t), a prediction of v(t+dt) (with the
//   half-step velocity alone the scheme is only first order for velocity-dependent forces),
//   and step_mean = v(t+dt/2), exactly (x(t+dt) - x(t))/dt;
//   v(t+dt) = v(t+dt/2) + dt/2 a(t+dt).
//   Spins the same, without an angle. State: the predicted velocities (now), rewritten
//   every step. At t = 0 there is no half step to predict from: start() sets now = v(0),
//   w(0), the actual velocities, and re-evaluates F(0), so that a(0) carries the damping
//   terms of Eqs 5 and 6 (with now = 0 two approaching overlapping spheres would start
//   with F = kn delta instead of kn (delta + tau_n |v_n|)).
//
// GearFourValue ("gear3"): the Gear predictor-corrector with four values (x, v, a, b =
// da/dt), "third order" in Allen & Tildesley's naming, for second-order equations:
//   predict (Taylor): x += dt v + dt^2/2 a + dt^3/6 b;  v += dt a + dt^2/2 b;  a += dt b
//   forces at the predicted x with now = predicted v and step_mean = the predicted step
//   average v + dt/2 a + dt^2/6 b (a, b before prediction), i.e. (x_p - x)/dt;
//   correct with da = F/m - a_p and c = (1/6, 5/6, 1, 1/3) on the scaled values
//   (x, dt v, dt^2/2 a, dt^3/6 b): x += dt^2/12 da, v += 5 dt/12 da, a += da, b += da/dt.
//   Spins the same corrector, without an angle. State: a, b and their angular counterparts
//   (checkpointed), and the step-mean velocities.
//   b at t = 0 is differenced along the trajectory (start): setting it to zero would cost
//   the method its order (a start-up error of O(dt^2) globally).
#pragma once

#include <algorithm>
#include <limits>
#include <vector>

#include "particles.hpp"

namespace bagnold {

// The velocities the force loop reads, (N, 3) rows.
struct ForceVelocities {
    const double* velocity_now;        // at the force time: damping (Eqs 5, 6)
    const double* omega_now;
    const double* velocity_step_mean;  // averaged over the step: the Eq 4 increment
    const double* omega_step_mean;
};

// An integrator array written to and read from checkpoints under its name.
struct NamedArray {
    const char* name;
    std::vector<double>* values;
};

// Components that move: (x, y, z) in 3D, (x, z) in 2D; spins: all three in 3D, y in 2D.
template <int D>
struct MovingComponents {
    static constexpr int translations = D == 3 ? 3 : 2;
    static constexpr int rotations = D == 3 ? 3 : 1;
    static constexpr int translation_axis(int c) { return D == 3 ? c : 2 * c; }
    static constexpr int rotation_axis(int c) { return D == 3 ? c : 1; }
};

template <int D>
class VelocityVerlet {
    using Axes = MovingComponents<D>;

public:
    static constexpr const char* name = "velocity-verlet";

    void resize(long n) {
        predicted_velocity_.assign(3 * n, 0.0);
        predicted_omega_.assign(3 * n, 0.0);
    }
    void permute(const std::vector<long>& order) {
        apply_order(predicted_velocity_, order, 3);
        apply_order(predicted_omega_, order, 3);
    }
    std::vector<NamedArray> checkpoint_state() { return {}; }  // nothing beyond x, v, w, F, T

    ForceVelocities force_velocities(const Particles& p) const {
        return {predicted_velocity_.data(), predicted_omega_.data(), p.velocity.data(),
                p.omega.data()};
    }

    // a(0) = F(0)/m is all the scheme needs, with F(0) damped by the velocities at t = 0:
    // now = v(0), w(0), then the forces again (restore_forces() resets the contact history
    // to the state before the first evaluation and evaluates).
    template <class EvaluateForces, class RestoreForces>
    void start(Particles& p, double /*dt*/, long /*contacts*/, EvaluateForces&&,
               RestoreForces&& restore_forces) {
        predicted_velocity_ = p.velocity;
        predicted_omega_ = p.omega;
        restore_forces();
    }

    // Half kick and drift; returns max |x - x_origin|^2 (NaN if some is not finite).
    double advance_to_force_time(Particles& p, double dt, const double* x_origin,
                                 int threads) {
        const double half = 0.5 * dt;
        double* x = p.position.data();
        double* v = p.velocity.data();
        double* w = p.omega.data();
        const double* f = p.force.data();
        const double* t = p.torque.data();
        const double* inv_mass = p.inv_mass.data();
        const double* inv_inertia = p.inv_inertia.data();
        double* v_pred = predicted_velocity_.data();
        double* w_pred = predicted_omega_.data();
        const long count = p.count;
        double max_d2 = 0.0;
        bool nonfinite = false;
        (void)threads;
#pragma omp parallel for num_threads(threads) if (threads > 1) schedule(static) \
    reduction(max : max_d2) reduction(|| : nonfinite)
        for (long i = 0; i < count; ++i) {
            const double im = half * inv_mass[i], ii = half * inv_inertia[i];
            double d2 = 0.0;
            for (int c = 0; c < Axes::translations; ++c) {
                const long k = 3 * i + Axes::translation_axis(c);
                const double dv = im * f[k];
                v[k] += dv;             // v(t + dt/2)
                x[k] += dt * v[k];      // x(t + dt)
                v_pred[k] = v[k] + dv;  // predicted v(t + dt), for damping
                const double moved = x[k] - x_origin[k];
                d2 += moved * moved;
            }
            for (int c = 0; c < Axes::rotations; ++c) {
                const long k = 3 * i + Axes::rotation_axis(c);
                const double dw = ii * t[k];
                w[k] += dw;
                w_pred[k] = w[k] + dw;
            }
            nonfinite = nonfinite || !(d2 == d2);
            max_d2 = std::max(max_d2, d2);
        }
        return nonfinite ? std::numeric_limits<double>::quiet_NaN() : max_d2;
    }

    // Second half kick with the new forces.
    void complete_step(Particles& p, double dt, int threads) {
        const double half = 0.5 * dt;
        const long count = p.count;
        (void)threads;
#pragma omp parallel for num_threads(threads) if (threads > 1) schedule(static)
        for (long i = 0; i < count; ++i) {
            const double im = half * p.inv_mass[i], ii = half * p.inv_inertia[i];
            for (int c = 0; c < Axes::translations; ++c) {
                const long k = 3 * i + Axes::translation_axis(c);
                p.velocity[k] += im * p.force[k];
            }
            for (int c = 0; c < Axes::rotations; ++c) {
                const long k = 3 * i + Axes::rotation_axis(c);
                p.omega[k] += ii * p.torque[k];
            }
        }
    }

private:
    std::vector<double> predicted_velocity_, predicted_omega_;  // v(t + dt) for damping
};

template <int D>
class GearFourValue {
    using Axes = MovingComponents<D>;

public:
    static constexpr const char* name = "gear3";

    void resize(long n) {
        for (auto* v : arrays()) v->assign(3 * n, 0.0);
    }
    void permute(const std::vector<long>& order) {
        for (auto* v : arrays()) apply_order(*v, order, 3);
    }
    std::vector<NamedArray> checkpoint_state() {
        return {{"accel", &accel_},
                {"jerk", &jerk_},
                {"angular_accel", &angular_accel_},
                {"angular_jerk", &angular_jerk_}};
    }

    ForceVelocities force_velocities(const Particles& p) const {
        return {p.velocity.data(), p.omega.data(), step_mean_velocity_.data(),
                step_mean_omega_.data()};
    }

    // a(0) from the forces of the initial state, and b(0) = da/dt differenced along the
    // trajectory x(s) = x + s v + s^2/2 a, s = +-h, h = dt/1000: centrally, or one-sided on
    // the side where no contact opens or closes (a force that jumps has no derivative
    // there). evaluate_forces() computes F, T at the present particle state and returns
    // the contact count; restore_forces() is called once x, v, w are back, to undo what the
    // probes changed (contact history, F, T).
    template <class EvaluateForces, class RestoreForces>
    void start(Particles& p, double dt, long contacts_now, EvaluateForces&& evaluate_forces,
               RestoreForces&& restore_forces) {
        const long n3 = 3 * p.count;
        for (long k = 0; k < n3; ++k) {
            accel_[k] = p.force[k] * p.inv_mass[k / 3];
            angular_accel_[k] = p.torque[k] * p.inv_inertia[k / 3];
        }
        const std::vector<double> x0 = p.position, v0 = p.velocity, w0 = p.omega;
        const double h = 1e-3 * dt;
        std::vector<double> a_side[2], al_side[2];
        long contacts_side[2];
        for (int side = 0; side < 2; ++side) {
            const double s = side == 0 ? h : -h;
            for (long k = 0; k < n3; ++k) {
                p.position[k] = x0[k] + s * v0[k] + 0.5 * s * s * accel_[k];
                p.velocity[k] = v0[k] + s * accel_[k];
                p.omega[k] = w0[k] + s * angular_accel_[k];
            }
            contacts_side[side] = evaluate_forces();
            a_side[side].resize(n3);
            al_side[side].resize(n3);
            for (long k = 0; k < n3; ++k) {
                a_side[side][k] = p.force[k] * p.inv_mass[k / 3];
                al_side[side][k] = p.torque[k] * p.inv_inertia[k / 3];
            }
        }
        const bool forward_ok = contacts_side[0] == contacts_now;
        const bool backward_ok = contacts_side[1] == contacts_now;
        for (long k = 0; k < n3; ++k) {
            if (forward_ok && backward_ok) {
                jerk_[k] = (a_side[0][k] - a_side[1][k]) / (2.0 * h);
                angular_jerk_[k] = (al_side[0][k] - al_side[1][k]) / (2.0 * h);
            } else if (forward_ok) {
                jerk_[k] = (a_side[0][k] - accel_[k]) / h;
                angular_jerk_[k] = (al_side[0][k] - angular_accel_[k]) / h;
            } else if (backward_ok) {
                jerk_[k] = (accel_[k] - a_side[1][k]) / h;
                angular_jerk_[k] = (angular_accel_[k] - al_side[1][k]) / h;
            } else {
                jerk_[k] = angular_jerk_[k] = 0.0;
            }
        }
        p.position = x0;
        p.velocity = v0;
        p.omega = w0;
        restore_forces();
    }

    // Predictor; returns max |x - x_origin|^2 over the particles.
    double advance_to_force_time(Particles& p, double dt, const double* x_origin,
                                 int /*threads*/) {
        const double dt2 = dt * dt / 2.0, dt3 = dt * dt * dt / 6.0;
        double max_d2 = 0.0;
        for (long i = 0; i < p.count; ++i) {
            double d2 = 0.0;
            for (int c = 0; c < Axes::translations; ++c) {
                const long k = 3 * i + Axes::translation_axis(c);
                const double a = accel_[k], b = jerk_[k];
                p.position[k] += dt * p.velocity[k] + dt2 * a + dt3 * b;
                step_mean_velocity_[k] = p.velocity[k] + 0.5 * dt * a + dt * dt / 6.0 * b;
                p.velocity[k] += dt * a + dt2 * b;
                accel_[k] = a + dt * b;
                const double moved = p.position[k] - x_origin[k];
                d2 += moved * moved;
            }
            for (int c = 0; c < Axes::rotations; ++c) {
                const long k = 3 * i + Axes::rotation_axis(c);
                const double aa = angular_accel_[k], ab = angular_jerk_[k];
                step_mean_omega_[k] = p.omega[k] + 0.5 * dt * aa + dt * dt / 6.0 * ab;
                p.omega[k] += dt * aa + dt2 * ab;
                angular_accel_[k] = aa + dt * ab;
            }
            if (!(d2 <= max_d2)) max_d2 = d2;
        }
        return max_d2;
    }

    // Corrector with the forces at the predicted state.
    void complete_step(Particles& p, double dt, int /*threads*/) {
        const double cx = dt * dt / 12.0, cv = 5.0 * dt / 12.0, cb = 1.0 / dt;
        for (long i = 0; i < p.count; ++i) {
            for (int c = 0; c < Axes::translations; ++c) {
                const long k = 3 * i + Axes::translation_axis(c);
                const double da = p.force[k] * p.inv_mass[i] - accel_[k];  // corrected - predicted
                p.position[k] += cx * da;
                p.velocity[k] += cv * da;
                accel_[k] += da;
                jerk_[k] += cb * da;
            }
            for (int c = 0; c < Axes::rotations; ++c) {
                const long k = 3 * i + Axes::rotation_axis(c);
                const double dw = p.torque[k] * p.inv_inertia[i] - angular_accel_[k];
                p.omega[k] += cv * dw;
                angular_accel_[k] += dw;
                angular_jerk_[k] += cb * dw;
            }
        }
    }

private:
    std::vector<double> accel_, jerk_, angular_accel_, angular_jerk_;  // a, b = da/dt
    std::vector<double> step_mean_velocity_, step_mean_omega_;         // for Eq 4

    std::vector<std::vector<double>*> arrays() {
        return {&accel_, &jerk_, &angular_accel_, &angular_jerk_, &step_mean_velocity_,
                &step_mean_omega_};
    }
};

}  // namespace bagnold
