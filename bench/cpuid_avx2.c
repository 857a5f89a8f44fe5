/* An LD_PRELOAD library that hides AVX-512 from the process it is loaded into, so
 * that a tool with no instruction-set switch (ONNX Runtime's MLAS) picks its AVX2
 * kernels on an AVX-512 machine: bench/compare --isa avx2 loads it into the ORT run.
 *
 *   cc -O2 -shared -fPIC -o cpuid_avx2.so bench/cpuid_avx2.c
 *   LD_PRELOAD=./cpuid_avx2.so python ...
 *
 * It turns on Linux's CPUID faulting (arch_prctl ARCH_SET_CPUID, 0), so that every
 * CPUID instruction in the process raises SIGSEGV; the handler runs the real CPUID
 * with faulting briefly off, clears the AVX-512 feature bits of leaf 7 and steps
 * over the instruction. Threads inherit the setting. x86-64 Linux only, and only on
 * CPUs with CPUID faulting (the cpuid_fault flag in /proc/cpuinfo): where the kernel
 * refuses, it says so and exits 2 rather than let the run go on unmasked. A fault
 * that is not a CPUID goes to the default action, so a real crash still crashes. */
#define _GNU_SOURCE
#include <asm/prctl.h>
#include <cpuid.h>
#include <signal.h>
#include <stdint.h>
#include <string.h>
#include <sys/syscall.h>
#include <ucontext.h>
#include <unistd.h>

/* Leaf 7, sub-leaf 0: EBX AVX512F DQ IFMA PF ER CD BW VL; ECX VBMI VBMI2 VNNI BITALG
 * VPOPCNTDQ; EDX 4VNNIW 4FMAPS VP2INTERSECT FP16. Sub-leaf 1: EAX AVX512_BF16. */
#define LEAF7_EBX ((1u << 16) | (1u << 17) | (1u << 21) | (1u << 26) | (1u << 27) | (1u << 28) | (1u << 30) | (1u << 31))
#define LEAF7_ECX ((1u << 1) | (1u << 6) | (1u << 11) | (1u << 12) | (1u << 14))
#define LEAF7_EDX ((1u << 2) | (1u << 3) | (1u << 8) | (1u << 23))
#define LEAF7_1_EAX (1u << 5)

static long cpuid_faulting(int on) { return syscall(SYS_arch_prctl, ARCH_SET_CPUID, on ? 0 : 1); }

static void hide_avx512(uint32_t leaf, uint32_t sub, uint32_t r[4]) {
    if (leaf != 7) return;
    if (sub == 0) {
        r[1] &= ~LEAF7_EBX;
        r[2] &= ~LEAF7_ECX;
        r[3] &= ~LEAF7_EDX;
    } else if (sub == 1) {
        r[0] &= ~LEAF7_1_EAX;
    }
}

static void on_fault(int sig, siginfo_t *info, void *context) {
    (void)info;
    greg_t *g = ((ucontext_t *)context)->uc_mcontext.gregs;
    const unsigned char *ip = (const unsigned char *)g[REG_RIP];
    if (ip[0] != 0x0f || ip[1] != 0xa2) { /* not CPUID: let the fault happen again, unhandled */
        signal(sig, SIG_DFL);
        return;
    }
    uint32_t leaf = (uint32_t)g[REG_RAX], sub = (uint32_t)g[REG_RCX], r[4];
    cpuid_faulting(0);
    __cpuid_count(leaf, sub, r[0], r[1], r[2], r[3]);
    cpuid_faulting(1);
    hide_avx512(leaf, sub, r);
    g[REG_RAX] = r[0], g[REG_RBX] = r[1], g[REG_RCX] = r[2], g[REG_RDX] = r[3];
    g[REG_RIP] += 2;
}

__attribute__((constructor)) static void start(void) {
    struct sigaction action;
    memset(&action, 0, sizeof action);
    action.sa_sigaction = on_fault;
    action.sa_flags = SA_SIGINFO;
    sigemptyset(&action.sa_mask);
    static const char refused[] = "cpuid_avx2: this kernel or CPU has no CPUID faulting; AVX-512 cannot be hidden\n";
    if (sigaction(SIGSEGV, &action, NULL) != 0 || cpuid_faulting(1) != 0) {
        if (write(2, refused, sizeof refused - 1) < 0) _exit(2);
        _exit(2);
    }
}
