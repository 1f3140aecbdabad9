// The mixed-precision batch kernel (mixed_kernel.hpp), compiled once per instruction set:
// CMake builds this file twice, with BAGNOLD_KERNEL_NAMESPACE = portable (the compiler's
// default target) and = avx2 (-mavx2, no FMA), and BAGNOLD_KERNEL_DISPATCH defined in the
// portable build only, which holds the run-time choice between them.
#include <cmath>
#include <cstdlib>
#include <string>

#include "mixed_kernel.hpp"

#ifndef BAGNOLD_KERNEL_NAMESPACE
#error "BAGNOLD_KERNEL_NAMESPACE must be defined (CMakeLists.txt)"
#endif

namespace bagnold::mixed {
namespace BAGNOLD_KERNEL_NAMESPACE {

struct Float3 {
    float x, y, z;
};

// Eq 3: v_t = v12 - (v12 . n) n - (a1 w1 + a2 w2) x n, with a1 w1 + a2 w2 = S - (delta/2) W
// (mixed_kernel.hpp). In 2D the spins are (0, s_y, 0) and y stays 0.
template <int D>
inline Float3 surface_velocity(float v_x, float v_y, float v_z, float n_x, float n_y,
                               float n_z, float s_x, float s_y, float s_z, float w_x,
                               float w_y, float w_z, float half_overlap) {
    const float vn = v_x * n_x + v_y * n_y + v_z * n_z;
    const float l_y = s_y - w_y * half_overlap;
    if constexpr (D == 3) {
        const float l_x = s_x - w_x * half_overlap;
        const float l_z = s_z - w_z * half_overlap;
        return {v_x - n_x * vn - (l_y * n_z - l_z * n_y),
                v_y - n_y * vn - (l_z * n_x - l_x * n_z),
                v_z - n_z * vn - (l_x * n_y - l_y * n_x)};
    } else {
        return {v_x - n_x * vn - l_y * n_z, 0.0f, v_z - n_z * vn + l_y * n_x};
    }
}

// One batch. Every line is the float twin of contact_law.hpp's contact_force and
// tangential.hpp's ElasticFriction, in the same order, with the branches made selects.
template <int D, bool Hertz, int T>
void run_batch(Batch& b, const Parameters& p) {
    constexpr bool friction = T != NONE;
    constexpr bool damped = T == ELASTIC_DAMPED;
    const long n = static_cast<long>(b.count);
    const float* __restrict rx = b.stream(RX);
    const float* __restrict ry = b.stream(RY);
    const float* __restrict rz = b.stream(RZ);
    const float* __restrict sum_r = b.stream(SUM_R);
    const float* __restrict inv_deff = b.stream(INV_DEFF);
    const float* __restrict vx = b.stream(VX);
    const float* __restrict vy = b.stream(VY);
    const float* __restrict vz = b.stream(VZ);
    const float* __restrict ax = b.stream(AX);
    const float* __restrict ay = b.stream(AY);
    const float* __restrict az = b.stream(AZ);
    const float* __restrict sx = b.stream(SX);
    const float* __restrict sy = b.stream(SY);
    const float* __restrict sz = b.stream(SZ);
    const float* __restrict wx = b.stream(WX);
    const float* __restrict wy = b.stream(WY);
    const float* __restrict wz = b.stream(WZ);
    const float* __restrict nsx = b.stream(NSX);
    const float* __restrict nsy = b.stream(NSY);
    const float* __restrict nsz = b.stream(NSZ);
    const float* __restrict nwx = b.stream(NWX);
    const float* __restrict nwy = b.stream(NWY);
    const float* __restrict nwz = b.stream(NWZ);
    float* __restrict ux = b.stream(UX);
    float* __restrict uy = b.stream(UY);
    float* __restrict uz = b.stream(UZ);
    float* __restrict fx = b.stream(FX);
    float* __restrict fy = b.stream(FY);
    float* __restrict fz = b.stream(FZ);
    float* __restrict tx = b.stream(TX);
    float* __restrict ty = b.stream(TY);
    float* __restrict tz = b.stream(TZ);
    float* __restrict overlap_out = b.stream(OVERLAP);
    const float kn = p.kn, ks = p.ks, tau_n = p.tau_n, tau_s = p.tau_s, mu = p.mu, dt = p.dt;
    const bool clamp = p.clamp_attractive;
#pragma GCC ivdep
    for (long e = 0; e < n; ++e) {
        // Eq 1 and the normal
        const float r_x = rx[e], r_z = rz[e];
        const float r_y = D == 3 ? ry[e] : 0.0f;
        const float distance = std::sqrt(r_x * r_x + r_y * r_y + r_z * r_z);
        const float inv_distance = 1.0f / distance;
        const float n_x = r_x * inv_distance, n_y = r_y * inv_distance,
                    n_z = r_z * inv_distance;
        const float overlap = sum_r[e] - distance;
        const float f = Hertz ? std::sqrt(overlap * inv_deff[e]) : 1.0f;
        // Eq 2 and Eq 5
        const float v_x = vx[e], v_z = vz[e];
        const float v_y = D == 3 ? vy[e] : 0.0f;
        const float normal_velocity = v_x * n_x + v_y * n_y + v_z * n_z;
        float normal_magnitude = kn * f * (overlap - tau_n * normal_velocity);
        normal_magnitude = (clamp & (normal_magnitude < 0.0f)) ? 0.0f : normal_magnitude;
        float total_x = n_x * normal_magnitude, total_y = n_y * normal_magnitude,
              total_z = n_z * normal_magnitude;
        float torque_x = 0.0f, torque_y = 0.0f, torque_z = 0.0f;
        if constexpr (friction) {
            const float half_overlap = 0.5f * overlap;
            // Eq 4, step 1: u turned rigidly into the tangent plane (projected, rescaled to
            // its old length; a u already in the plane comes out unchanged, as in double)
            float u_x = ux[e], u_z = uz[e];
            float u_y = D == 3 ? uy[e] : 0.0f;
            const float u_normal = u_x * n_x + u_y * n_y + u_z * n_z;
            const float old_length2 = u_x * u_x + u_y * u_y + u_z * u_z;
            const float p_x = u_x - n_x * u_normal, p_y = u_y - n_y * u_normal,
                        p_z = u_z - n_z * u_normal;
            const float new_length2 = p_x * p_x + p_y * p_y + p_z * p_z;
            const bool turned = u_normal != 0.0f;
            const bool rescale = turned & (new_length2 > 0.0f);
            const float scale = std::sqrt(old_length2 / (rescale ? new_length2 : 1.0f));
            // turned: p rescaled (p itself when it has no length); else u as it was
            const float applied = rescale ? scale : 1.0f;
            u_x = turned ? p_x * applied : u_x;
            u_y = turned ? p_y * applied : u_y;
            u_z = turned ? p_z * applied : u_z;
            // Eq 3 with the step-averaged velocities
            const float a_y = D == 3 ? ay[e] : 0.0f;
            const float s_x = D == 3 ? sx[e] : 0.0f, s_z = D == 3 ? sz[e] : 0.0f;
            const float w_x = D == 3 ? wx[e] : 0.0f, w_z = D == 3 ? wz[e] : 0.0f;
            const Float3 vt = surface_velocity<D>(ax[e], a_y, az[e], n_x, n_y, n_z, s_x, sy[e],
                                                  s_z, w_x, wy[e], w_z, half_overlap);
            const float vt_x = vt.x, vt_y = vt.y, vt_z = vt.z;
            // Eq 4, step 2: the increment
            u_x += vt_x * dt;
            u_y += vt_y * dt;
            u_z += vt_z * dt;
            // Eq 6
            const float ks_f = ks * f;
            float ft_x = u_x * -ks_f, ft_y = u_y * -ks_f, ft_z = u_z * -ks_f;
            float now_x = 0.0f, now_y = 0.0f, now_z = 0.0f;
            if constexpr (damped) {
                const float s_x = D == 3 ? nsx[e] : 0.0f, s_z = D == 3 ? nsz[e] : 0.0f;
                const float w_x = D == 3 ? nwx[e] : 0.0f, w_z = D == 3 ? nwz[e] : 0.0f;
                const Float3 now = surface_velocity<D>(v_x, v_y, v_z, n_x, n_y, n_z, s_x,
                                                       nsy[e], s_z, w_x, nwy[e], w_z,
                                                       half_overlap);
                now_x = now.x;
                now_y = now.y;
                now_z = now.z;
                const float c = ks_f * tau_s;
                ft_x -= now_x * c;
                ft_y -= now_y * c;
                ft_z -= now_z * c;
            }
            // Step 3: the Coulomb cut |F_t| <= mu |F_n|, u set to the value that gives it
            const float limit = mu * std::fabs(normal_magnitude);
            const float ft2 = ft_x * ft_x + ft_y * ft_y + ft_z * ft_z;
            const bool slide = ft2 > limit * limit;
            const float cut = limit / std::sqrt(slide ? ft2 : 1.0f);
            ft_x = slide ? ft_x * cut : ft_x;
            ft_y = slide ? ft_y * cut : ft_y;
            ft_z = slide ? ft_z * cut : ft_z;
            const bool reset = slide & (ks_f > 0.0f);
            const float inv_ks_f = -1.0f / (ks_f > 0.0f ? ks_f : 1.0f);
            float reset_x = ft_x * inv_ks_f, reset_y = ft_y * inv_ks_f,
                  reset_z = ft_z * inv_ks_f;
            if constexpr (damped) {
                reset_x -= now_x * tau_s;
                reset_y -= now_y * tau_s;
                reset_z -= now_z * tau_s;
            }
            u_x = reset ? reset_x : u_x;
            u_y = reset ? reset_y : u_y;
            u_z = reset ? reset_z : u_z;
            ux[e] = u_x;
            uz[e] = u_z;
            if constexpr (D == 3) uy[e] = u_y;
            total_x += ft_x;
            total_y += ft_y;
            total_z += ft_z;
            // n x F_t
            torque_x = n_y * ft_z - n_z * ft_y;
            torque_y = n_z * ft_x - n_x * ft_z;
            torque_z = n_x * ft_y - n_y * ft_x;
        }
        fx[e] = total_x;
        fz[e] = total_z;
        if constexpr (D == 3) fy[e] = total_y;
        if constexpr (friction) {
            ty[e] = torque_y;
            if constexpr (D == 3) {
                tx[e] = torque_x;
                tz[e] = torque_z;
            }
        }
        overlap_out[e] = overlap;
    }
}

BatchFunction pick(int dimension, bool hertz, Tangential tangential) {
    // a table of the instantiations this build holds
    static const BatchFunction table[2][2][3] = {
        {{run_batch<2, false, NONE>, run_batch<2, false, ELASTIC>,
          run_batch<2, false, ELASTIC_DAMPED>},
         {run_batch<2, true, NONE>, run_batch<2, true, ELASTIC>,
          run_batch<2, true, ELASTIC_DAMPED>}},
        {{run_batch<3, false, NONE>, run_batch<3, false, ELASTIC>,
          run_batch<3, false, ELASTIC_DAMPED>},
         {run_batch<3, true, NONE>, run_batch<3, true, ELASTIC>,
          run_batch<3, true, ELASTIC_DAMPED>}},
    };
    return table[dimension == 3 ? 1 : 0][hertz ? 1 : 0][static_cast<int>(tangential)];
}

}  // namespace BAGNOLD_KERNEL_NAMESPACE

#ifdef BAGNOLD_KERNEL_DISPATCH
namespace avx2 {
BatchFunction pick(int dimension, bool hertz, Tangential tangential);
}

bool portable_requested() {
    const char* choice = std::getenv("BAGNOLD_MIXED_KERNEL");
    return choice != nullptr && std::string(choice) == "portable";
}

bool avx2_in_use() {
#if defined(__x86_64__) && defined(BAGNOLD_HAVE_AVX2_BUILD)
    return __builtin_cpu_supports("avx2");
#else
    return false;
#endif
}

BatchFunction batch_function(int dimension, bool hertz, Tangential tangential,
                             bool portable_only) {
#if defined(__x86_64__) && defined(BAGNOLD_HAVE_AVX2_BUILD)
    if (!portable_only && avx2_in_use()) return avx2::pick(dimension, hertz, tangential);
#endif
    (void)portable_only;
    return portable::pick(dimension, hertz, tangential);
}
#endif

}  // namespace bagnold::mixed
