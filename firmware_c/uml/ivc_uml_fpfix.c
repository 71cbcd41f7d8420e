/* LD_PRELOAD shim for linux.uml (hil/uml.py); host tool, not node firmware.
 *
 * Why: UML 6.1 saves/restores a guest process's FPU state with PTRACE_GETREGSET/SETREGSET
 * (NT_X86_XSTATE) using a fixed 832-byte buffer (legacy area + header + AVX).  On hosts whose
 * XSAVE area is larger (AVX-512 + AMX: ~11 KB) the kernel refuses a SETREGSET that is not exactly
 * the full size with EFAULT, UML prints "ptrace set fp regs failed, errno = 14" and init dies.
 * Fix: turn a short SETREGSET into GET (full size) + overlay UML's bytes + SET (full size).  The
 * components beyond UML's buffer keep the tracee's current values, which is what UML intended
 * (it never modifies them).  Everything else goes straight to the real ptrace. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <elf.h>
#include <stdarg.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

typedef long (*ptrace_fn)(enum __ptrace_request, pid_t, void *, void *);
static ptrace_fn real_ptrace;
static unsigned char full_buf[64 * 1024] __attribute__((aligned(64)));

__attribute__((constructor)) static void resolve(void)
{
    real_ptrace = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
}

long ptrace(enum __ptrace_request req, ...)
{
    va_list ap;
    pid_t pid;
    void *addr, *data;
    va_start(ap, req);
    pid = va_arg(ap, pid_t);
    addr = va_arg(ap, void *);
    data = va_arg(ap, void *);
    va_end(ap);
    if (req == PTRACE_SETREGSET && (unsigned long)addr == NT_X86_XSTATE && data != NULL) {
        struct iovec *iov = (struct iovec *)data;
        struct iovec full;
        long r;
        full.iov_base = full_buf;
        full.iov_len = sizeof full_buf;
        r = real_ptrace(PTRACE_GETREGSET, pid, addr, &full); /* iov_len becomes the full size */
        if (r == 0 && iov->iov_len < full.iov_len) {
            memcpy(full_buf, iov->iov_base, iov->iov_len);
            return real_ptrace(PTRACE_SETREGSET, pid, addr, &full);
        }
    }
    return real_ptrace(req, pid, addr, data);
}
