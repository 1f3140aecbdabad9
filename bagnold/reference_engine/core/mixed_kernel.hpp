// The mixed-precision contact kernel (`[run] precision = "mixed"`): Eqs 1-6 for a batch of
// touching pairs in float, laid out as structure-of-arrays so that the compiler runs the
// batch in SIMD lanes (8 with AVX2, 4 with the portable SSE2 build).
//
// What is float and what stays double (force_loop_mixed.hpp does the double parts):
//   double: positions, velocities, spins, the force and torque accumulation, and the stored
//           tangential displacement u_t (contact_history.hpp);
//   float:  the pair's relative position r12 (formed in double, with its periodic shift,
//           then rounded), the relative velocities and spin sums, and every per-contact
//           operation below: |r12|, n, delta (Eq 1), v_n (Eq 2), v_t (Eq 3), Eq 4's
//           rotation and increment, F_n (Eq 5), F_t with the Coulomb cut (Eq 6).
// The batch is branch-free: both sides of Eq 4's rescaling and of the Coulomb cut are
// computed and the right one selected, so that every lane runs the same instructions.
//
// Lever arms enter Eq 3 through two spin sums formed in double, S = a1' w1 + a2' w2 with
// a_i' = d_i/2 and W = w1 + w2: a1 w1 + a2 w2 = S - (delta/2) W (contact_law.hpp: a_i =
// d_i/2 - delta/2), so the batch needs no radii.
//
// One build of this header per instruction set (mixed_kernel.cpp, compiled twice): the
// AVX2 one is chosen at run time when the processor has it, else the portable one; both run
// the same IEEE operations in the same order (no fused multiply-add: -mavx2 alone does not
// enable FMA), so they give the same bits.
#pragma once

#include <cstddef>
#include <vector>

namespace bagnold::mixed {

// The float streams of a batch, each `capacity` long. In 2D the y streams of vectors and
// the x, z streams of spins are never touched.
enum Stream : int {
    RX, RY, RZ,             // r12 = r1 - r2 (with the periodic shift)
    SUM_R,                  // (d1 + d2)/2
    INV_DEFF,               // 1/d_eff
    VX, VY, VZ,             // v12 at the force time (damping, Eqs 5, 6)
    AX, AY, AZ,             // v12 step-averaged (the Eq 4 increment)
    SX, SY, SZ,             // S = (d1/2) w1 + (d2/2) w2, step-averaged
    WX, WY, WZ,             // W = w1 + w2, step-averaged
    NSX, NSY, NSZ,          // S at the force time (tau_s > 0 only)
    NWX, NWY, NWZ,          // W at the force time (tau_s > 0 only)
    UX, UY, UZ,             // u_t in, u_t out (Eq 4, with the Coulomb reset)
    FX, FY, FZ,             // total force on 1 by 2
    TX, TY, TZ,             // n x F_t (the torque on i is -a1 times it, on j -a2 times it)
    OVERLAP,                // delta
    STREAM_COUNT
};

// The tangential model of a batch: none (frictionless), Eqs 4 and 6, or Eqs 4 and 6 with
// Eq 6's damping term.
enum Tangential : int { NONE = 0, ELASTIC = 1, ELASTIC_DAMPED = 2 };

struct Parameters {
    float kn, ks, tau_n, tau_s, mu, dt;
    bool clamp_attractive;
};

struct Batch {
    std::size_t capacity = 0;
    std::size_t count = 0;
    std::vector<float> data;  // STREAM_COUNT x capacity

    float* stream(int s) { return data.data() + static_cast<std::size_t>(s) * capacity; }
    const float* stream(int s) const {
        return data.data() + static_cast<std::size_t>(s) * capacity;
    }
    // Grows (keeping nothing: called only when the batch is empty).
    void reserve(std::size_t n) {
        if (n <= capacity) return;
        capacity = (n + 7) / 8 * 8;
        data.assign(static_cast<std::size_t>(STREAM_COUNT) * capacity, 0.0f);
    }
};

// Runs the batch's `count` pairs: reads the input streams, writes u_t, F, n x F_t and delta.
using BatchFunction = void (*)(Batch&, const Parameters&);

// The kernel for dimension D, force law factor `Hertz` (f = sqrt(delta/d_eff), else 1) and
// tangential model T, for the best instruction set this processor has (`portable_only`:
// the portable build whatever the processor, so tests can compare the two builds' bits).
BatchFunction batch_function(int dimension, bool hertz, Tangential tangential,
                             bool portable_only);
// Whether the AVX2 build is the one batch_function picks here.
bool avx2_in_use();
// Whether the environment asks for the portable build (BAGNOLD_MIXED_KERNEL=portable): a
// diagnostic, to compare the two builds' bits on one machine.
bool portable_requested();

}  // namespace bagnold::mixed
