/* Test harness (not shipped; links GPL-3 simavr): runs the base firmware on an emulated
 * ATmega328P with UART0 bridged to a host pseudo-terminal, throttled to wall-clock time.
 *
 *   harness FIRMWARE.elf [-b BOOT_SEED] [-l]  (SIGUSR1 presses the reset button)
 * prints "PTY /dev/pts/N" on stdout, then serves until SIGTERM/SIGINT (or the AVR crashes).
 *
 * With -l (lock-step, external plant) the wheels are someone else's (the PyBullet robot of
 * stereotrav's closed-loop simulation) and simulated time is theirs too: no wall-clock
 * throttle and no wheel model. Each line "A T_US LEFT_UM RIGHT_UM" on stdin runs the AVR up to
 * simulated time T_US while the two wheels' travel moves linearly to LEFT_UM / RIGHT_UM
 * (quadrature edges into the encoder pins, one at a time); the harness then answers
 * "P DUTY_L REV_L DUTY_R REV_R AVR_US" on stdout: the motor outputs the firmware sets. Between
 * lines the AVR runs only while UART bytes are moving (a few ms ahead at most, caught up by
 * the next line), so the host's commands are answered while the world waits.
 * Our own bridge instead of simavr's uart_pty part: it polls the pty from the simulation loop
 * (no thread, lower latency), respects the UART's XON/XOFF, and exits without uart_pty_stop()
 * (which can hang). Simulated time is kept within ~1 ms of wall time: unthrottled it runs
 * several times faster and the firmware's deadman/TTL would fire early.
 *
 * The harness is also the motors and wheels: it reads the PWM duty (OCR0A/OCR0B) and direction
 * pins (PD7, PB0), runs each wheel as a first-order lag (tau 20 ms) to duty/255 * 1.5 m/s, and
 * drives quadrature encoder signals (A on PD2/PD3, B on PD4/PB1, one step per 0.25 mm, so one
 * A edge per 0.5 mm) into the firmware, which does its odometry from them.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_eeprom.h>
#include <simavr/avr_extint.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_elf.h>

static volatile sig_atomic_t g_quit, g_reset;
static int g_lockstep;
static int g_master = -1;
static int g_xon = 1;
static uint8_t g_out[8192];
static size_t g_out_len;

/* data-space addresses on the ATmega328P */
#define A_PORTB 0x25
#define A_PORTD 0x2B
#define A_OCR0A 0x47
#define A_OCR0B 0x48
#define FULL_MM_S 1500.0
#define TAU_S 0.020
#define STEP_MM 0.25

typedef struct {
    double v, pos_mm;
    long steps;
    avr_irq_t *a, *b;
} wheel_t;

static const uint8_t QUAD_A[4] = {0, 1, 1, 0}, QUAD_B[4] = {0, 0, 1, 1};

static void wheel_update(wheel_t *w, uint8_t duty, int reverse, double dt) {
    double target = duty / 255.0 * FULL_MM_S * (reverse ? -1.0 : 1.0);
    w->v += (target - w->v) * (dt / (TAU_S + dt));
    w->pos_mm += w->v * dt;
    long want = (long)(w->pos_mm >= 0 ? w->pos_mm / STEP_MM : w->pos_mm / STEP_MM - 1);
    while (w->steps != want) { /* one quadrature step at a time, as a real encoder would */
        w->steps += want > w->steps ? 1 : -1;
        int q = (int)(((w->steps % 4) + 4) % 4);
        avr_raise_irq(w->a, QUAD_A[q]);
        avr_raise_irq(w->b, QUAD_B[q]);
    }
}

static wheel_t g_left, g_right;
static avr_cycle_count_t g_plant_last;
#define PLANT_MAX_CYCLES 16000 /* re-read the PWM at least every 1 ms */

static double next_step_s(const wheel_t *w) {
    if (w->v == 0.0) return 1.0;
    double edge = (w->v > 0 ? (double)(w->steps + 1) : (double)w->steps) * STEP_MM;
    double t = (edge - w->pos_mm) / w->v;
    return t > 0 ? t : 0.0;
}

/* A simavr cycle timer scheduled at the next encoder step (or 1 ms), so the plant also runs
 * while the firmware sleeps, and one step at a time: the firmware's ISR always sees each A edge
 * before the next B edge, as with a real encoder at these speeds. */
static avr_cycle_count_t plant_timer(avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)param;
    double f = (double)avr->frequency;
    double dt = (double)(when - g_plant_last) / f;
    g_plant_last = when;
    wheel_update(&g_left, avr->data[A_OCR0A], (avr->data[A_PORTD] >> 7) & 1, dt);
    wheel_update(&g_right, avr->data[A_OCR0B], avr->data[A_PORTB] & 1, dt);
    double t = next_step_s(&g_left), tr = next_step_s(&g_right);
    if (tr < t) t = tr;
    avr_cycle_count_t n = (avr_cycle_count_t)(t * f) + 1;
    if (n > PLANT_MAX_CYCLES) n = PLANT_MAX_CYCLES;
    if (n < 64) n = 64;
    return when + n;
}

static void on_signal(int sig) { if (sig == SIGUSR1) g_reset = 1; else g_quit = 1; }

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    if (g_out_len < sizeof(g_out)) g_out[g_out_len++] = (uint8_t)value;
}
static void xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; g_xon = 1; }
static void xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; g_xon = 0; }

/* The firmware sleeps between interrupts; do not let simavr usleep() there: we throttle. */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long) { (void)avr; (void)how_long; }

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Lock-step mode: one quadrature step of wheel w towards position want (in steps). */
static void quad_step(wheel_t *w, long want) {
    w->steps += want > w->steps ? 1 : -1;
    int q = (int)(((w->steps % 4) + 4) % 4);
    avr_raise_irq(w->a, QUAD_A[q]);
    avr_raise_irq(w->b, QUAD_B[q]);
}

static long um_to_steps(double um) {
    double s = um / (STEP_MM * 1000.0);
    return (long)(s >= 0 ? s : s - 1);
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: %s FIRMWARE.elf [-b SEED] [-l]\n", argv[0]); return 2; }
    uint32_t seed = (uint32_t)time(NULL) ^ (uint32_t)getpid();
    for (int i = 2; i < argc; i++) {
        if (!strcmp(argv[i], "-b") && i + 1 < argc) seed = (uint32_t)strtoul(argv[++i], NULL, 0);
        else if (!strcmp(argv[i], "-l")) g_lockstep = 1;
    }

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) { fprintf(stderr, "cannot read %s\n", argv[1]); return 1; }
    avr_t *avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) { fprintf(stderr, "simavr has no atmega328p\n"); return 1; }
    avr_init(avr);
    avr->frequency = 16000000;
    avr_load_firmware(avr, &fw);
    avr->sleep = no_sleep;
    avr->log = 0;

    /* An EEPROM with history: the firmware's boot counter starts somewhere random. */
    uint8_t ee[4] = {(uint8_t)seed, (uint8_t)(seed >> 8), (uint8_t)(seed >> 16), (uint8_t)(seed >> 24)};
    avr_eeprom_desc_t d = {.ee = ee, .offset = 0, .size = 4};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_t *to_avr = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);
    avr_irq_t *xon = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON);
    avr_irq_t *xoff = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF);
    if (xon) avr_irq_register_notify(xon, xon_hook, NULL);
    if (xoff) avr_irq_register_notify(xoff, xoff_hook, NULL);

    g_master = posix_openpt(O_RDWR | O_NOCTTY);
    if (g_master < 0 || grantpt(g_master) || unlockpt(g_master)) { perror("pty"); return 1; }
    const char *slave = ptsname(g_master);
    int sfd = open(slave, O_RDWR | O_NOCTTY); /* keep it open: no EIO before the host opens */
    struct termios t;
    tcgetattr(sfd, &t);
    cfmakeraw(&t);
    tcsetattr(sfd, TCSANOW, &t);
    fcntl(g_master, F_SETFL, fcntl(g_master, F_GETFL) | O_NONBLOCK);
    printf("PTY %s\n", slave);
    fflush(stdout);

    prctl(PR_SET_PDEATHSIG, SIGTERM); /* never outlive the test (or bench) that started us */
    if (getppid() == 1) g_quit = 1;
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
    signal(SIGUSR1, on_signal); /* the reset button */

    wheel_t *left = &g_left, *right = &g_right;
    left->a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
    left->b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4);
    right->a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3);
    right->b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1);
    /* simavr polls a low INT pin every cycle ("strict level trigger") even in any-edge mode:
     * that made the emulation 3x slower than real time. The firmware only uses edges. */
    avr_extint_set_strict_lvl_trig(avr, EXTINT_IRQ_OUT_INT0, 0);
    avr_extint_set_strict_lvl_trig(avr, EXTINT_IRQ_OUT_INT1, 0);
    avr_raise_irq(left->a, 0); avr_raise_irq(left->b, 0);
    avr_raise_irq(right->a, 0); avr_raise_irq(right->b, 0);
    g_plant_last = avr->cycle;
    if (!g_lockstep) avr_cycle_timer_register(avr, PLANT_MAX_CYCLES, plant_timer, NULL);

    const double f = (double)avr->frequency;
    const double t0 = now_s();
    const avr_cycle_count_t c0 = avr->cycle;
    uint8_t in[512];
    size_t in_len = 0, in_pos = 0;
    int state = cpu_Running;
    if (g_lockstep) {
        fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);
        char line[256];
        size_t line_len = 0;
        int pending = 0;               /* an "A" line being executed */
        avr_cycle_count_t to_cyc = 0, from_cyc = 0;
        double from_l = 0, from_r = 0, to_l = 0, to_r = 0;
        avr_cycle_count_t busy_until = 0; /* keep running this long after UART traffic */
        while (!g_quit && state != cpu_Done && state != cpu_Crashed) {
            if (!pending) { /* the next command line, if any */
                ssize_t n = read(0, line + line_len, sizeof line - 1 - line_len);
                if (n == 0) break; /* the bridge is gone */
                if (n > 0) line_len += (size_t)n;
                char *nl = memchr(line, '\n', line_len);
                if (nl) {
                    *nl = 0;
                    double t_us, l_um, r_um;
                    if (sscanf(line, "A %lf %lf %lf", &t_us, &l_um, &r_um) == 3) {
                        from_cyc = avr->cycle;
                        from_l = to_l; from_r = to_r;
                        to_l = l_um; to_r = r_um;
                        to_cyc = c0 + (avr_cycle_count_t)(t_us * 1e-6 * f);
                        pending = 1;
                    }
                    size_t used = (size_t)(nl - line) + 1;
                    memmove(line, nl + 1, line_len - used);
                    line_len -= used;
                }
            }
            int uart_busy = in_pos < in_len || g_out_len > 0 || avr->cycle < busy_until;
            if (pending || uart_busy) {
                avr_cycle_count_t until = avr->cycle + 1600;
                if (pending && to_cyc > avr->cycle && until > to_cyc) until = to_cyc;
                while (avr->cycle < until && state != cpu_Done && state != cpu_Crashed) state = avr_run(avr);
                if (pending) {
                    double span = (double)(to_cyc > from_cyc ? to_cyc - from_cyc : 1);
                    double a = to_cyc > from_cyc ? (double)(avr->cycle - from_cyc) / span : 1.0;
                    if (a > 1.0) a = 1.0;
                    wheel_t *ws[2] = {left, right};
                    double pl[2] = {from_l + a * (to_l - from_l), from_r + a * (to_r - from_r)};
                    for (int k = 0; k < 2; k++) {
                        long want = um_to_steps(pl[k]);
                        while (ws[k]->steps != want && state != cpu_Done && state != cpu_Crashed) {
                            quad_step(ws[k], want);
                            /* let the encoder ISR see this edge before the next one */
                            avr_cycle_count_t u2 = avr->cycle + 200;
                            while (avr->cycle < u2 && state != cpu_Done && state != cpu_Crashed) state = avr_run(avr);
                        }
                    }
                    if (avr->cycle >= to_cyc) {
                        pending = 0;
                        printf("P %u %u %u %u %.0f\n", avr->data[A_OCR0A], (avr->data[A_PORTD] >> 7) & 1,
                               avr->data[A_OCR0B], avr->data[A_PORTB] & 1,
                               (double)(avr->cycle - c0) / f * 1e6);
                        fflush(stdout);
                    }
                }
            } else {
                /* idle: wait for a command or UART bytes (the AVR's time stands still) */
                fd_set rf;
                FD_ZERO(&rf);
                FD_SET(0, &rf);
                FD_SET(g_master, &rf);
                struct timeval tv = {0, 2000};
                select(g_master + 1, &rf, NULL, NULL, &tv);
            }
            if (in_pos == in_len) {
                ssize_t n = read(g_master, in, sizeof in);
                in_len = n > 0 ? (size_t)n : 0;
                in_pos = 0;
                if (in_len) busy_until = avr->cycle + 48000; /* 3 ms to answer */
            }
            while (in_pos < in_len && g_xon) avr_raise_irq(to_avr, in[in_pos++]);
            if (g_out_len) {
                ssize_t n = write(g_master, g_out, g_out_len);
                if (n > 0) { memmove(g_out, g_out + n, g_out_len - (size_t)n); g_out_len -= (size_t)n; }
                busy_until = avr->cycle + 16000;
            }
            if (g_reset) { g_reset = 0; avr_reset(avr); g_xon = 1; }
        }
        if (state == cpu_Crashed) fprintf(stderr, "harness: AVR crashed at pc=0x%x\n", avr->pc);
        fflush(stderr);
        _exit(state == cpu_Crashed ? 3 : 0);
    }
    while (!g_quit && state != cpu_Done && state != cpu_Crashed) {
        if (g_reset) { g_reset = 0; avr_reset(avr); g_xon = 1; left->v = right->v = 0;
            g_plant_last = avr->cycle;
            avr_cycle_timer_register(avr, PLANT_MAX_CYCLES, plant_timer, NULL); }
        /* run ~100 us of simulated time */
        avr_cycle_count_t until = avr->cycle + 1600;
        while (avr->cycle < until && state != cpu_Done && state != cpu_Crashed) state = avr_run(avr);
        /* host -> AVR */
        if (in_pos == in_len) {
            ssize_t n = read(g_master, in, sizeof in);
            in_len = n > 0 ? (size_t)n : 0;
            in_pos = 0;
        }
        /* all we have, while the UART FIFO has room (it raises XOFF when full): bytes then
         * arrive at the baud rate, not one per loop turn (a sleeping AVR makes a turn ~1 ms) */
        while (in_pos < in_len && g_xon) avr_raise_irq(to_avr, in[in_pos++]);
        /* AVR -> host */
        if (g_out_len) {
            ssize_t n = write(g_master, g_out, g_out_len);
            if (n > 0) { memmove(g_out, g_out + n, g_out_len - (size_t)n); g_out_len -= (size_t)n; }
        }
        /* throttle: simulated time must not run ahead of wall time */
        double sim = (double)(avr->cycle - c0) / f;
        double ahead = sim - (now_s() - t0);
        if (ahead > 0.0002) {
            struct timespec ts = {0, (long)(ahead * 1e9)};
            nanosleep(&ts, NULL);
        }
    }
    if (state == cpu_Crashed) fprintf(stderr, "harness: AVR crashed at pc=0x%x\n", avr->pc);
    if (getenv("HARNESS_DEBUG")) fprintf(stderr, "wheels: left %.1f mm (%ld steps), right %.1f mm (%ld steps)\n", left->pos_mm, left->steps, right->pos_mm, right->steps);
    fflush(stderr);
    _exit(state == cpu_Crashed ? 3 : 0);
}
