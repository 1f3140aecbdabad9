// Small fixed-size vectors for the pair kernel, specialised by dimension.
//
// Storage is always (N, 3) row-major doubles so that numpy sees the same layout in 2D and
// 3D. In 2D the motion is confined to the x-z plane: Vec<2> holds the (x, z) components only
// and Spin<2> the y component of an angular velocity, so a 2D scene never touches y.
#pragma once

#include <cmath>

namespace bagnold {

template <int D>
struct Vec;

template <>
struct Vec<3> {
    double x = 0.0, y = 0.0, z = 0.0;
    static Vec load(const double* a, long i) { return {a[3 * i], a[3 * i + 1], a[3 * i + 2]}; }
    void store(double* a, long i) const { a[3 * i] = x; a[3 * i + 1] = y; a[3 * i + 2] = z; }
    void add_to(double* a, long i) const { a[3 * i] += x; a[3 * i + 1] += y; a[3 * i + 2] += z; }
    void sub_from(double* a, long i) const { a[3 * i] -= x; a[3 * i + 1] -= y; a[3 * i + 2] -= z; }
    Vec operator+(const Vec& o) const { return {x + o.x, y + o.y, z + o.z}; }
    Vec operator-(const Vec& o) const { return {x - o.x, y - o.y, z - o.z}; }
    Vec operator-() const { return {-x, -y, -z}; }
    Vec operator*(double s) const { return {x * s, y * s, z * s}; }
    Vec& operator+=(const Vec& o) { x += o.x; y += o.y; z += o.z; return *this; }
    Vec& operator-=(const Vec& o) { x -= o.x; y -= o.y; z -= o.z; return *this; }
    Vec& operator*=(double s) { x *= s; y *= s; z *= s; return *this; }
    bool is_zero() const { return x == 0.0 && y == 0.0 && z == 0.0; }
};

template <>
struct Vec<2> {
    double x = 0.0, z = 0.0;
    static Vec load(const double* a, long i) { return {a[3 * i], a[3 * i + 2]}; }
    void store(double* a, long i) const { a[3 * i] = x; a[3 * i + 2] = z; }
    void add_to(double* a, long i) const { a[3 * i] += x; a[3 * i + 2] += z; }
    void sub_from(double* a, long i) const { a[3 * i] -= x; a[3 * i + 2] -= z; }
    Vec operator+(const Vec& o) const { return {x + o.x, z + o.z}; }
    Vec operator-(const Vec& o) const { return {x - o.x, z - o.z}; }
    Vec operator-() const { return {-x, -z}; }
    Vec operator*(double s) const { return {x * s, z * s}; }
    Vec& operator+=(const Vec& o) { x += o.x; z += o.z; return *this; }
    Vec& operator-=(const Vec& o) { x -= o.x; z -= o.z; return *this; }
    Vec& operator*=(double s) { x *= s; z *= s; return *this; }
    bool is_zero() const { return x == 0.0 && z == 0.0; }
};

inline double dot(const Vec<3>& a, const Vec<3>& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline double dot(const Vec<2>& a, const Vec<2>& b) { return a.x * b.x + a.z * b.z; }
template <int D>
inline double norm2(const Vec<D>& a) { return dot(a, a); }

// Angular velocity / torque: a full vector in 3D, the y component in 2D.
template <int D>
struct Spin;

template <>
struct Spin<3> : Vec<3> {
    Spin() = default;
    Spin(const Vec<3>& v) : Vec<3>(v) {}
    Spin(double a, double b, double c) : Vec<3>{a, b, c} {}
    static Spin load(const double* a, long i) { return Spin(Vec<3>::load(a, i)); }
    Spin operator*(double s) const { return Spin(Vec<3>::operator*(s)); }
    Spin operator+(const Spin& o) const { return Spin(Vec<3>::operator+(o)); }
};

template <>
struct Spin<2> {
    double y = 0.0;
    static Spin load(const double* a, long i) { return {a[3 * i + 1]}; }
    void store(double* a, long i) const { a[3 * i + 1] = y; }
    void add_to(double* a, long i) const { a[3 * i + 1] += y; }
    Spin operator*(double s) const { return {y * s}; }
    Spin operator+(const Spin& o) const { return {y + o.y}; }
    Spin& operator+=(const Spin& o) { y += o.y; return *this; }
};

// w x n
inline Vec<3> cross(const Spin<3>& w, const Vec<3>& n) {
    return {w.y * n.z - w.z * n.y, w.z * n.x - w.x * n.z, w.x * n.y - w.y * n.x};
}
inline Vec<2> cross(const Spin<2>& w, const Vec<2>& n) {
    // (0, w, 0) x (nx, 0, nz) = (w nz, 0, -w nx)
    return {w.y * n.z, -w.y * n.x};
}
// a x b, as a spin (torque)
inline Spin<3> cross_to_spin(const Vec<3>& a, const Vec<3>& b) {
    return Spin<3>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
inline Spin<2> cross_to_spin(const Vec<2>& a, const Vec<2>& b) {
    // y component of (ax, 0, az) x (bx, 0, bz) = az bx - ax bz
    return {a.z * b.x - a.x * b.z};
}

}  // namespace bagnold
