/* Guest helper for running the HIL inside User-Mode Linux (hil/uml.py); not node firmware.
 *
 *   ivc_uml_helper insmod FILE.ko   load a module with init_module(2): kmod's insmod in the
 *        guest fails with EINVAL ("Invalid parameters") on this UML kernel (its finit_module
 *        path); init_module with the file's bytes works. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>
/* One exit path: the fd and the buffer are released on every outcome. */
static int insmod(const char *path)
{
    struct stat st;
    char *buf = NULL;
    ssize_t got = 0;
    int rc = 1;
    int fd = open(path, O_RDONLY);
    if (fd < 0) {
        fprintf(stderr, "ivc_uml_helper: %s: %s\n", path, strerror(errno));
        return 1;
    }
    if (fstat(fd, &st) != 0) {
        fprintf(stderr, "ivc_uml_helper: %s: %s\n", path, strerror(errno));
        goto out;
    }
    if (!S_ISREG(st.st_mode) || st.st_size <= 0) {
        fprintf(stderr, "ivc_uml_helper: %s: not a regular, non-empty file\n", path);
        goto out;
    }
    buf = malloc((size_t)st.st_size);
    if (buf == NULL) {
        fprintf(stderr, "ivc_uml_helper: %s: out of memory (%lld bytes)\n", path, (long long)st.st_size);
        goto out;
    }
    while (got < st.st_size) {
        ssize_t n = read(fd, buf + got, (size_t)(st.st_size - got));
        if (n <= 0) {
            break;
        }
        got += n;
    }
    if (got != st.st_size) {
        fprintf(stderr, "ivc_uml_helper: cannot read %s\n", path);
        goto out;
    }
    if (syscall(SYS_init_module, buf, (unsigned long)st.st_size, "") != 0 && errno != EEXIST) {
        fprintf(stderr, "ivc_uml_helper: init_module %s: %s\n", path, strerror(errno));
        goto out;
    }
    rc = 0;
out:
    free(buf);
    close(fd);
    return rc;
}

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "insmod") == 0) {
        return insmod(argv[2]);
    }
    fprintf(stderr, "usage: %s insmod FILE.ko\n", argv[0]);
    return 2;
}
