/* CAN HAL: the only thing the node main needs from the platform.  ivc_can_linux.c implements it
 * on SocketCAN; an MCU port implements the same four functions on its CAN peripheral (its receive
 * empties the peripheral's FIFO into the array). */
#ifndef IVC_CAN_HAL_H
#define IVC_CAN_HAL_H

#include <stddef.h>
#include <stdint.h>

#define IVC_CAN_MAX_LEN 64u

typedef struct {
    uint32_t id;
    uint8_t len;
    uint8_t data[IVC_CAN_MAX_LEN];
} ivc_can_frame_t;

typedef struct {
    int fd;
    int fd_mode; /* CAN FD frames enabled */
} ivc_can_hal_t;

/* Returns 0 on success; on failure -1 and a human readable message in err. */
int ivc_can_open(ivc_can_hal_t *h, const char *ifname, int fd_mode, char *err, size_t errlen);
/* Receive what is queued, up to max frames, waiting at most timeout_us for the first (0: do not
 * wait).  Returns the number of frames stored in f[0..], 0 on timeout or a signal, -1 on error.
 * One call takes a whole group of frames: the node judges its watchdog only once the queue is
 * empty, and inside User-Mode Linux every system call traps to the host. */
int ivc_can_recv(ivc_can_hal_t *h, ivc_can_frame_t *f, unsigned max, uint32_t timeout_us);
/* 0 = sent, -1 = error */
int ivc_can_send(ivc_can_hal_t *h, const ivc_can_frame_t *f);
void ivc_can_close(ivc_can_hal_t *h);

#endif
