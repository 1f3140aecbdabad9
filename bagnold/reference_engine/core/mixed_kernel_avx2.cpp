// The AVX2 build of the mixed-precision batch kernel: the same source as the portable one,
// compiled with -mavx2 into namespace bagnold::mixed::avx2 (CMakeLists.txt).
#include "mixed_kernel.cpp"
