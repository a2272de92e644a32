/* paddle_sim: the hapticd reference firmware on simavr, driving a simulated haptic
 * paddle, its UART bridged to a pseudo-terminal (the host opens it as it would
 * /dev/ttyACM0).
 *
 *   paddle_sim FIRMWARE.elf [key=value ...]
 *
 * The paddle (handle coordinates, x in m towards +, positive with a positive duty):
 *   M x'' = F - B x',   F = duty * dir * torque * rs / (rp * rh)
 * duty from timer 0's OC0B (pin 5: (OCR0B + 1) / 256 in fast PWM, the pin level when
 * PWM is off, 0 when the pin is an input), dir from pin 8 (HIGH: +1, LOW: -1); the
 * motor as a torque source proportional to duty (no back-EMF, no inductance),
 * stepped every 10 us of AVR time (semi-implicit Euler). The sensor follows the motor
 * pulley's angle theta_p = x / rh * rs / rp: the MR sensor's output (ADC2) a sawtooth
 * of period pi from mr_low over mr_span ADC counts, or (sensor=spi) a 14-bit angle
 * read over SPI.
 *
 * Pacing: AVR time is held at or behind wall time * speed (speed=1: real time; 0: as
 * fast as simavr goes); a simavr slower than that falls behind and says so (the
 * "speed" lines). At speed s < 1 the whole board runs s times slower than the host's
 * clock (its UART, its watchdog, its PWM). The paddle's mass and damping are in the
 * board's time: right for a board-paced host (driver.pacing: board), whose ticks are
 * the board's periods. For a host-paced loop, timescale=host gives them in wall time
 * instead (M s^2 and B s in AVR time), so a loop at R Hz on the wall clock meets the
 * paddle it expects.
 * A scripted hand (hand=TRAVEL, m; 0: none), for a bring-up's step 1 with nobody at the
 * handle: hand_at s of AVR time after the first byte from the host (its HELLO), a spring
 * (hand_stiffness, N/m) and a damper (critical for the paddle's mass) on a target that
 * goes from where the handle is then TRAVEL m out (its sign: which way first; + is a
 * positive duty's way) and back at hand_speed m/s, holds there hand_hold s, and lets
 * go: the hand then pushes nothing, as a person asked to let go. Lines "hand on
 * travel=T" and "hand off x=X" (m) mark it. Times and speed in the board's time, as the
 * paddle's mass (timescale=host: the host's); defaults hand_at=1 hand_speed=0.05
 * hand_stiffness=200 hand_hold=0.3.
 * Keys: pty (a symlink made to the pty), mass, damping, torque, rh, rs, rp, x0, speed,
 * baud (the line's, as the firmware's BAUD), timescale (board | host), garbage, mr_low,
 * mr_span, sensor (mr | spi), hand, hand_at, hand_speed, hand_stiffness, hand_hold.
 *
 * Signals: SIGUSR1 garbage both ways (garbage= bytes each way, a 0x00 every 6th),
 * SIGUSR2 a board reset, SIGHUP the cable pulled (the pty closed; the board runs on),
 * SIGTERM/SIGINT exit. stdout, one line per event, AVR time first: "ready pty=...",
 * "pwm on duty=D", "pwm off rx_ago=S" (AVR seconds since the board last received a
 * byte), "garbage n=N", "reset", "unplug", "speed avr=S wall=S rx=N tx=N".
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_spi.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>
#include <simavr/sim_time.h>
#include <stdarg.h>

/* ATmega328P data-space addresses of the registers the paddle reads */
#define R_DDRB 0x24
#define R_PORTB 0x25
#define R_DDRD 0x2A
#define R_PORTD 0x2B
#define R_TCCR0A 0x44
#define R_OCR0B 0x48

#define STEP_US 10
#define IO_US 50 /* the pty polled, the paddle stepped (5 steps), the pace kept */

static struct {
  double mass, damping, torque, rh, rs, rp, x0, speed, mr_low, mr_span, baud;
  int garbage, spi, host_time;
  const char *pty;
  double hand, hand_at, hand_speed, hand_stiffness, hand_hold;
} cfg = {0.05, 0.01, 0.03, 0.090, 0.073152, 0.004191, 0.0, 1.0, 30, 964, 1e6, 64, 0, 0, NULL,
         0.0, 1.0, 0.05, 200.0, 0.3};

static avr_t *avr;
static avr_irq_t *uart_in, *adc_in, *spi_in;
static int master = -1;
static int xon = 1, unplugged;
static volatile sig_atomic_t sig_garbage, sig_reset, sig_unplug, sig_quit;
static double x, v, duty_frac;
static int pwm_on, last_duty = -1;
static avr_cycle_count_t last_rx;
static unsigned char in_buf[8192], out_buf[8192];
static size_t in_r, in_w, out_n;
static struct timespec wall0;
static int spi_index;
static unsigned long n_read, n_raised, n_sent;
static avr_cycle_count_t line_free; /* when the line can carry the next byte in */
static double hand_t0 = -1, hand_x0; /* AVR s the hand starts (-1: no byte yet), from where */
static int hand_state; /* 0 waiting, 1 pushing, 2 let go */

static double avr_s(void) { return (double)avr->cycle / avr->frequency; }

static double wall_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (t.tv_sec - wall0.tv_sec) + 1e-9 * (t.tv_nsec - wall0.tv_nsec);
}

static void say(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void say(const char *fmt, ...) {
  va_list ap;
  printf("%.6f ", avr_s());
  va_start(ap, fmt);
  vprintf(fmt, ap);
  va_end(ap);
  putchar('\n');
  fflush(stdout);
}

static double pulley_angle(void) { return (x + cfg.x0) / cfg.rh * cfg.rs / cfg.rp; }

static void update_sensor(void) {
  double th = pulley_angle();
  if (!cfg.spi) {
    double ph = th / M_PI + 0.3;
    double frac = ph - floor(ph);
    int adc = (int)(cfg.mr_low + floor(frac * cfg.mr_span));
    if (adc > 1023) adc = 1023;
    uint32_t mv = (uint32_t)((adc * 5000 + 1022) / 1023);
    avr_raise_irq(adc_in, mv);
  }
}

static uint16_t spi_angle_word(void) {
  double turns = pulley_angle() / (2 * M_PI) + 0.3;
  uint16_t a = (uint16_t)((long)floor((turns - floor(turns)) * 16384.0) & 0x3FFF);
  uint16_t p = 0;
  for (int i = 0; i < 15; i++) p ^= (a >> i) & 1;
  return (uint16_t)(a | (p << 15));
}

static void spi_byte(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param;
  static uint16_t w; /* the sensor latches its angle at a frame's first byte */
  if (spi_index % 2 == 0) w = spi_angle_word();
  avr_raise_irq(spi_in, spi_index++ % 2 == 0 ? w >> 8 : w & 0xFF);
}

static void spi_cs(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  if (value) spi_index = 0;
}

static void uart_out(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  if (!unplugged && out_n < sizeof out_buf) out_buf[out_n++] = (unsigned char)value;
}

static void uart_xon(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param;
  xon = 1;
}

static void uart_xoff(avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param;
  xon = 0;
}

static void drive(void) {
  const uint8_t *d = avr->data;
  double frac;
  int duty8;
  if (!(d[R_DDRD] & 0x20)) {
    frac = 0, duty8 = 0; /* pin 5 an input: the motor driver's input pulled low */
  } else if (d[R_TCCR0A] & 0x20) {
    duty8 = d[R_OCR0B] + 1, frac = duty8 / 256.0;
  } else {
    duty8 = (d[R_PORTD] & 0x20) ? 256 : 0, frac = duty8 / 256.0;
  }
  int dir = ((d[R_DDRB] & 1) && (d[R_PORTB] & 1)) ? 1 : -1;
  duty_frac = frac * dir;
  int on = frac > 0;
  if (on != pwm_on) {
    if (on) say("pwm on duty=%d", duty8 * dir);
    else say("pwm off rx_ago=%.6f", (double)(avr->cycle - last_rx) / avr->frequency);
    pwm_on = on;
  }
  last_duty = duty8 * dir;
}

/* The scripted hand's target at AVR time t (s), and whether it still holds the handle. */
static int hand_target(double t, double *target) {
  if (cfg.hand == 0 || hand_t0 < 0 || t < hand_t0 || hand_state == 2) return 0;
  if (hand_state == 0) {
    hand_state = 1, hand_x0 = x;
    say("hand on travel=%g", cfg.hand);
  }
  double way = fabs(cfg.hand), s = (t - hand_t0) * cfg.hand_speed;
  if (s >= 2 * way + cfg.hand_hold * cfg.hand_speed) {
    hand_state = 2;
    say("hand off x=%.6f", x);
    return 0;
  }
  double out = s < way ? s : s < 2 * way ? 2 * way - s : 0;
  *target = hand_x0 + (cfg.hand > 0 ? out : -out);
  return 1;
}

static void physics(void) {
  drive();
  double dt = STEP_US * 1e-6, target = 0;
  double f = duty_frac * cfg.torque * cfg.rs / (cfg.rp * cfg.rh);
  int held = hand_target(avr_s(), &target);
  double c = 2 * sqrt(cfg.hand_stiffness * cfg.mass); /* the hand's damping: critical */
  for (int i = 0; i < IO_US / STEP_US; i++) {
    double fh = held ? cfg.hand_stiffness * (target - x) - c * v : 0;
    v += dt * (f + fh - cfg.damping * v) / cfg.mass;
    x += dt * v;
  }
  update_sensor();
}

static void unplug(void) {
  if (master >= 0) close(master);
  master = -1;
  unplugged = 1;
  out_n = 0;
  in_r = in_w = 0;
  if (cfg.pty) unlink(cfg.pty);
  say("unplug");
}

static void garbage(void) {
  unsigned char junk[256];
  int n = cfg.garbage < (int)sizeof junk ? cfg.garbage : (int)sizeof junk;
  /* random bytes with a 0x00 every 6th: each delimiter ends a (bad) frame */
  for (int i = 0; i < n; i++) junk[i] = i % 6 == 5 ? 0 : (unsigned char)(1 + rand() % 255);
  for (int i = 0; i < n && out_n < sizeof out_buf; i++) out_buf[out_n++] = junk[i];
  for (int i = 0; i < n; i++) in_buf[in_w++ % sizeof in_buf] = junk[n - 1 - i];
  say("garbage n=%d", n);
}

static void set_uart_raw(void) {
  uint32_t f = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
  f &= ~AVR_UART_FLAG_STDIO;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
}

static void pump_io(void) {
  if (master < 0) return;
  unsigned char buf[512];
  ssize_t r = read(master, buf, sizeof buf);
  if (r > 0) {
    for (ssize_t i = 0; i < r; i++) in_buf[in_w++ % sizeof in_buf] = buf[i];
    n_read += (unsigned long)r;
    if (hand_t0 < 0) hand_t0 = avr_s() + cfg.hand_at; /* the host is here: the hand's clock */
  }
  /* bytes reach the AVR at the line's rate (11 bit times each, as simavr's UART
   * counts them), never faster: the host's excess waits here, as on a real wire */
  avr_cycle_count_t byte_cycles = (avr_cycle_count_t)(avr->frequency * 11.0 / cfg.baud);
  if (line_free < avr->cycle - 4 * byte_cycles) line_free = avr->cycle - 4 * byte_cycles;
  while (xon && in_r != in_w && line_free <= avr->cycle) {
    last_rx = avr->cycle;
    avr_raise_irq(uart_in, in_buf[in_r++ % sizeof in_buf]);
    n_raised++;
    line_free += byte_cycles;
  }
  if (out_n) {
    ssize_t w = write(master, out_buf, out_n);
    if (w > 0) {
      memmove(out_buf, out_buf + w, out_n - (size_t)w);
      out_n -= (size_t)w;
      n_sent += (unsigned long)w;
    }
  }
}

/* Hold AVR time at most at wall time * speed: wait on the pty (a byte from the host
 * ends the wait at once) while `cycle` is ahead. simavr calls this for each sleep of
 * the AVR (avr->sleep), and the I/O timer for a busy AVR. */
static void pace_to(avr_cycle_count_t cycle) {
  static double last_report;
  double w = wall_s();
  if (w - last_report >= 1.0) {
    say("speed avr=%.3f wall=%.3f rx=%lu tx=%lu pending=%lu xon=%d", avr_s(), w, n_raised,
        n_sent, (unsigned long)(in_w - in_r), xon);
    last_report = w;
  }
  if (cfg.speed <= 0) return;
  double ahead = (double)cycle / avr->frequency / cfg.speed - w;
  if (ahead > 0) {
    long us = (long)(ahead * 1e6);
    struct timeval tv = {us / 1000000, us % 1000000};
    fd_set rs;
    FD_ZERO(&rs);
    if (master >= 0) FD_SET(master, &rs);
    select(master + 1, &rs, NULL, NULL, &tv);
  }
}

static void sleep_hook(avr_t *a, avr_cycle_count_t how_long) {
  pace_to(a->cycle + how_long);
}

static avr_cycle_count_t io_timer(avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a; (void)param;
  if (sig_unplug && !unplugged) unplug();
  if (sig_garbage) {
    sig_garbage = 0;
    garbage();
  }
  physics();
  pump_io();
  pace_to(avr->cycle);
  return when + avr_usec_to_cycles(avr, IO_US);
}

static void on_signal(int sig) {
  if (sig == SIGUSR1) sig_garbage = 1;
  else if (sig == SIGUSR2) sig_reset = 1;
  else if (sig == SIGHUP) sig_unplug = 1;
  else sig_quit = 1;
}

static void parse(int argc, char **argv) {
  for (int i = 2; i < argc; i++) {
    char *eq = strchr(argv[i], '=');
    if (!eq) {
      fprintf(stderr, "paddle_sim: %s: expected key=value\n", argv[i]);
      exit(2);
    }
    *eq = 0;
    const char *k = argv[i], *val = eq + 1;
    double d = atof(val);
    if (!strcmp(k, "pty")) cfg.pty = val;
    else if (!strcmp(k, "mass") && d > 0) cfg.mass = d;
    else if (!strcmp(k, "damping") && d >= 0) cfg.damping = d;
    else if (!strcmp(k, "torque")) cfg.torque = d;
    else if (!strcmp(k, "rh") && d > 0) cfg.rh = d;
    else if (!strcmp(k, "rs") && d > 0) cfg.rs = d;
    else if (!strcmp(k, "rp") && d > 0) cfg.rp = d;
    else if (!strcmp(k, "x0")) cfg.x0 = d;
    else if (!strcmp(k, "speed") && d >= 0) cfg.speed = d;
    else if (!strcmp(k, "baud") && d >= 1200) cfg.baud = d;
    else if (!strcmp(k, "garbage") && d >= 0) cfg.garbage = (int)d;
    else if (!strcmp(k, "mr_low") && d >= 0) cfg.mr_low = d;
    else if (!strcmp(k, "mr_span") && d > 0) cfg.mr_span = d;
    else if (!strcmp(k, "hand") && fabs(d) <= 1) cfg.hand = d;
    else if (!strcmp(k, "hand_at") && d >= 0) cfg.hand_at = d;
    else if (!strcmp(k, "hand_speed") && d > 0) cfg.hand_speed = d;
    else if (!strcmp(k, "hand_stiffness") && d > 0) cfg.hand_stiffness = d;
    else if (!strcmp(k, "hand_hold") && d >= 0) cfg.hand_hold = d;
    else if (!strcmp(k, "timescale") && (!strcmp(val, "board") || !strcmp(val, "host")))
      cfg.host_time = !strcmp(val, "host");
    else if (!strcmp(k, "sensor") && (!strcmp(val, "mr") || !strcmp(val, "spi")))
      cfg.spi = !strcmp(val, "spi");
    else {
      fprintf(stderr, "paddle_sim: %s=%s: unknown key or bad value\n", k, val);
      exit(2);
    }
  }
}

int main(int argc, char **argv) {
  if (argc < 2) {
    fprintf(stderr,
            "usage: paddle_sim FIRMWARE.elf [key=value ...]\n"
            "  keys: pty mass damping torque rh rs rp x0 speed baud timescale=board|host\n"
            "        garbage mr_low mr_span sensor=mr|spi\n"
            "  a scripted hand for a bring-up's step 1: hand=TRAVEL (m, its sign the way\n"
            "        first; 0: none) hand_at hand_speed hand_stiffness hand_hold\n"
            "  (see the top of paddle_sim.c)\n");
    return 2;
  }
  parse(argc, argv);
  if (cfg.host_time && cfg.speed > 0) { /* the paddle as the host sees it in wall time */
    cfg.mass *= cfg.speed * cfg.speed;
    cfg.damping *= cfg.speed;
    cfg.hand_speed /= cfg.speed, cfg.hand_at *= cfg.speed, cfg.hand_hold *= cfg.speed;
  }
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(argv[1], &fw) != 0) {
    fprintf(stderr, "paddle_sim: %s: cannot read the firmware\n", argv[1]);
    return 2;
  }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) return 2;
  avr_init(avr);
  avr->frequency = 16000000;
  avr->vcc = avr->avcc = avr->aref = 5000;
  avr_load_firmware(avr, &fw);
  avr->frequency = 16000000;
  avr->log = 0;
  avr->sleep = sleep_hook;

  int slave;
  char name[256];
  if (openpty(&master, &slave, name, NULL, NULL) < 0) {
    perror("paddle_sim: openpty");
    return 1;
  }
  struct termios tio;
  tcgetattr(slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio);
  tcgetattr(master, &tio);
  cfmakeraw(&tio);
  tcsetattr(master, TCSANOW, &tio);
  /* the slave stays open here too: the master then reads as idle, not hung up, while
   * no host has the port open */
  (void)slave;
  fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
  if (cfg.pty) {
    unlink(cfg.pty);
    if (symlink(name, cfg.pty) != 0) {
      fprintf(stderr, "paddle_sim: %s: %s\n", cfg.pty, strerror(errno));
      return 1;
    }
  }

  set_uart_raw();
  uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                          uart_xon, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                          uart_xoff, NULL);
  adc_in = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC2);
  spi_in = avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_OUTPUT),
                          spi_byte, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 2), spi_cs, NULL);
  update_sensor();

  signal(SIGUSR1, on_signal);
  signal(SIGUSR2, on_signal);
  signal(SIGHUP, on_signal);
  signal(SIGTERM, on_signal);
  signal(SIGINT, on_signal);
  clock_gettime(CLOCK_MONOTONIC, &wall0);
  avr_cycle_timer_register_usec(avr, IO_US, io_timer, NULL);
  say("ready pty=%s", name);

  while (!sig_quit) {
    if (sig_reset) {
      sig_reset = 0;
      avr_reset(avr);
      avr->sleep = sleep_hook;
      set_uart_raw();
      xon = 1;
          avr_cycle_timer_register_usec(avr, IO_US, io_timer, NULL);
      say("reset");
    }
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      say("stopped state=%d", state);
      break;
    }
  }
  say("exit");
  if (cfg.pty && !unplugged) unlink(cfg.pty);
  return 0;
}
