/* SocketCAN implementation of ivc_can_hal.h (raw socket, optional CAN FD). */
#define _GNU_SOURCE /* recvmmsg */
#include "ivc_can_hal.h"

#include <errno.h>
#include <net/if.h>
#include <sys/select.h>
#include <sys/time.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

int ivc_can_open(ivc_can_hal_t *h, const char *ifname, int fd_mode, char *err, size_t errlen)
{
    struct sockaddr_can addr;
    unsigned idx;
    int s;

    h->fd = -1;
    h->fd_mode = fd_mode;
    s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        if (errno == EAFNOSUPPORT) {
            snprintf(err, errlen, "socket(AF_CAN): %s: this kernel has no CAN support "
                     "(modprobe can can-raw vcan, or run inside User-Mode Linux via hil.uml)", strerror(errno));
        } else {
            snprintf(err, errlen, "socket(AF_CAN): %s", strerror(errno));
        }
        return -1;
    }
    idx = if_nametoindex(ifname);
    if (idx == 0u) {
        snprintf(err, errlen, "CAN interface '%s' does not exist (%s); create a virtual one with: "
                 "ip link add dev %s type vcan && ip link set %s mtu 72 && ip link set up %s",
                 ifname, strerror(errno), ifname, ifname, ifname);
        close(s);
        return -1;
    }
    if (fd_mode) {
        int on = 1;
        if (setsockopt(s, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof on) != 0) {
            snprintf(err, errlen, "CAN_RAW_FD_FRAMES on %s: %s", ifname, strerror(errno));
            close(s);
            return -1;
        }
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)idx;
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) != 0) {
        snprintf(err, errlen, "bind to %s: %s", ifname, strerror(errno));
        close(s);
        return -1;
    }
    h->fd = s;
    return 0;
}

/* frames taken per receive call (the node main asks for at most this many) */
#define IVC_CAN_RECV_BATCH 64u

/* 1 if the raw frame is one of ours to hand on (data frame, standard or extended id) */
static int take_frame(const struct canfd_frame *cf, unsigned n_bytes, ivc_can_frame_t *f)
{
    if (n_bytes != (unsigned)CAN_MTU && n_bytes != (unsigned)CANFD_MTU) {
        return 0; /* not a CAN frame: ignore */
    }
    if (cf->can_id & (CAN_ERR_FLAG | CAN_RTR_FLAG)) {
        return 0;
    }
    f->id = cf->can_id & (cf->can_id & CAN_EFF_FLAG ? CAN_EFF_MASK : CAN_SFF_MASK);
    if (cf->can_id & CAN_EFF_FLAG) {
        f->id |= 0x80000000u; /* keep extended ids distinct: they are never ours */
    }
    f->len = cf->len > IVC_CAN_MAX_LEN ? (uint8_t)IVC_CAN_MAX_LEN : cf->len;
    memcpy(f->data, cf->data, f->len);
    return 1;
}

int ivc_can_recv(ivc_can_hal_t *h, ivc_can_frame_t *f, unsigned max, uint32_t timeout_us)
{
    struct canfd_frame cf[IVC_CAN_RECV_BATCH];
    struct iovec iov[IVC_CAN_RECV_BATCH];
    struct mmsghdr mm[IVC_CAN_RECV_BATCH];
    unsigned i, got = 0u;
    int n;

    if (max > IVC_CAN_RECV_BATCH) {
        max = IVC_CAN_RECV_BATCH;
    }
    if (max == 0u) {
        return 0;
    }
    if (timeout_us > 0u) {
        /* select rather than poll: microsecond timeouts keep the watchdog reaction tight
         * (SO_RCVTIMEO would round them up to whole jiffies) */
        fd_set rd;
        struct timeval tv;
        int r;
        FD_ZERO(&rd);
        FD_SET(h->fd, &rd);
        tv.tv_sec = (time_t)(timeout_us / 1000000u);
        tv.tv_usec = (suseconds_t)(timeout_us % 1000000u);
        r = select(h->fd + 1, &rd, NULL, NULL, &tv);
        if (r < 0) {
            return errno == EINTR ? 0 : -1;
        }
        if (r == 0) {
            return 0;
        }
    }
    /* everything queued in one system call (a group's frames, and what came while this process
     * was descheduled): recvmmsg, never blocking, since select said the queue is not empty */
    memset(mm, 0, sizeof mm[0] * max);
    for (i = 0u; i < max; ++i) {
        iov[i].iov_base = &cf[i];
        iov[i].iov_len = sizeof cf[i];
        mm[i].msg_hdr.msg_iov = &iov[i];
        mm[i].msg_hdr.msg_iovlen = 1;
    }
    n = recvmmsg(h->fd, mm, max, MSG_DONTWAIT, NULL);
    if (n < 0) {
        return errno == EINTR || errno == EAGAIN ? 0 : -1; /* EWOULDBLOCK is EAGAIN on Linux */
    }
    for (i = 0u; i < (unsigned)n; ++i) {
        got += (unsigned)take_frame(&cf[i], mm[i].msg_len, &f[got]);
    }
    return (int)got;
}

int ivc_can_send(ivc_can_hal_t *h, const ivc_can_frame_t *f)
{
    struct canfd_frame cf;
    size_t mtu = h->fd_mode ? CANFD_MTU : CAN_MTU;
    memset(&cf, 0, sizeof cf);
    cf.can_id = f->id & CAN_SFF_MASK;
    cf.len = f->len;
    if (h->fd_mode) {
        cf.flags = CANFD_BRS;
    }
    memcpy(cf.data, f->data, f->len);
    for (;;) {
        ssize_t n = write(h->fd, &cf, mtu);
        if (n == (ssize_t)mtu) {
            return 0;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        return -1;
    }
}

void ivc_can_close(ivc_can_hal_t *h)
{
    if (h->fd >= 0) {
        close(h->fd);
        h->fd = -1;
    }
}
