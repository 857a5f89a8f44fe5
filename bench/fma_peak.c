/* One core's peak multiply-add rate, the ceiling the kernels' fractions of
 * peak are quoted against (docs/performance.md). Twelve independent chains of
 * vector FMAs hide the FMA latency on every x86 and Arm core we run on; the
 * chains only depend on themselves, so nothing but the FMA units limits them.
 * Built and run by bench/fma_peak; prints GFLOP/s (an FMA counts as 2). */
#include <stdio.h>
#include <time.h>

#define CHAINS 12
#define STEPS 100000000L

#define PEAK(NAME, T, BYTES)                                                  \
    typedef T NAME##_v __attribute__((vector_size(BYTES)));                   \
    static double NAME(void) {                                                \
        NAME##_v acc[CHAINS], mul, add;                                       \
        for (int l = 0; l < (int)(BYTES / sizeof(T)); l++) {                  \
            mul[l] = (T)0.999999;                                             \
            add[l] = (T)1e-7;                                                 \
        }                                                                     \
        for (int c = 0; c < CHAINS; c++) acc[c] = add * (T)c;                 \
        struct timespec t0, t1;                                               \
        clock_gettime(CLOCK_MONOTONIC, &t0);                                  \
        for (long s = 0; s < STEPS; s++) {                                    \
            /* Unrolled, so that the chains live in registers. */             \
            _Pragma("GCC unroll 12")                                          \
            for (int c = 0; c < CHAINS; c++) acc[c] = acc[c] * mul + add;     \
        }                                                                     \
        clock_gettime(CLOCK_MONOTONIC, &t1);                                  \
        T sink = 0;                                                           \
        for (int c = 0; c < CHAINS; c++) sink += acc[c][0];                   \
        double s = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec); \
        if (sink == (T)12345) puts("");                                       \
        return 2.0 * CHAINS * STEPS * (BYTES / sizeof(T)) / s / 1e9;          \
    }

#ifndef VECTOR_BYTES
#define VECTOR_BYTES 32
#endif
PEAK(peak_f64, double, VECTOR_BYTES)
PEAK(peak_f32, float, VECTOR_BYTES)

int main(void) {
    for (int round = 0; round < 3; round++)
        printf("%d-bit vectors: f64 %.1f GFLOP/s, f32 %.1f GFLOP/s (one core)\n",
               VECTOR_BYTES * 8, peak_f64(), peak_f32());
    return 0;
}
