/* The tick of a sweep point in plain C, for scale: bench_zwidth.py compiles it with cc.
 *
 * The same arithmetic as one tick of hapticd's loop (sim plant ZOH step, encoder
 * quantisation, Levant or FDM, the ΔP-PC, the wall, the constant push, the current
 * clip, the velocity check), over a grid of (K_e, B_e) × {levant, fdm} × {PC off, on}.
 * It prints: points, ticks run, CPU seconds, a checksum (so nothing is optimised away).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double checksum;

/* One point; returns the ticks it ran (fewer when the velocity check stops it). */
static long run(double K, double Be, int levant, int pc, long n) {
    const double T = 1e-4, cpm = 1e6, alpha = 12.0, lam = 5.0, dv = 0.1, fh = 2.0;
    const double xw = 0.002, M = 0.1, B = 0.5, imax = 20.0, vmax_counts = 2.0 * cpm * T;
    const double a = B / M, u = a * T;
    const double a_vv = exp(-u), c_xv = -expm1(-u) / a;
    const double c_xF = T * T * ((u - 1.0 + exp(-u)) / (u * u)) / M, c_vF = -expm1(-u) / B;
    double x = 0, v = 0, i = 0, z = NAN, u1 = 0, xprev_fd = NAN, xprev = 0, fe = 0, vm = 0, E = 0;
    long prev = 0, k;
    for (k = 0; k < n; k++) {
        x = x + c_xv * v + c_xF * i;
        v = a_vv * v + c_vF * i;
        long counts = (long)floor(x * cpm + 0.5);
        double xm = counts / cpm, ve;
        if (levant) {
            if (z != z) z = xm;
            double e = z - xm, uu;
            if (e > 0) { uu = u1 - lam * sqrt(e); ve = u1; u1 -= T * alpha; }
            else if (e < 0) { uu = u1 + lam * sqrt(-e); ve = u1; u1 += T * alpha; }
            else { uu = u1; ve = u1; }
            z += T * uu;
        } else {
            ve = (xprev_fd != xprev_fd) ? 0.0 : (xm - xprev_fd) / T;
            xprev_fd = xm;
        }
        double dE = (xm - xprev) * fe - T * fe * vm;
        xprev = xm;
        E += dE;
        double vc = 0.0;
        if (fe != 0.0 && pc) {
            vc = dE / (T * fe);
            if (vc > dv) vc = dv; else if (vc < -dv) vc = -dv;
        }
        vm = ve + vc;
        double d = xm - xw;
        fe = d > 0 ? K * d + Be * vm : 0.0;
        double cur = fh - fe;
        if (cur > imax) cur = imax; else if (cur < -imax) cur = -imax;
        long dc = counts - prev;
        prev = counts;
        if (dc > vmax_counts || dc < -vmax_counts) break; /* the velocity limit: a fault */
        i = cur;
    }
    checksum += E + x;
    return k;
}

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 10000;
    int nk = argc > 2 ? atoi(argv[2]) : 41, nb = argc > 3 ? atoi(argv[3]) : 23;
    struct timespec t0, t1;
    long points = 0, ticks = 0;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
    for (int lv = 0; lv < 2; lv++)
        for (int pc = 0; pc < 2; pc++)
            for (int ik = 0; ik < nk; ik++)
                for (int ib = 0; ib < nb; ib++) {
                    ticks += run(40000.0 * ik / (nk - 1), 22.0 * ib / (nb - 1), lv, pc, n);
                    points++;
                }
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
    double s = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
    printf("%ld %ld %.6f %.17g\n", points, ticks, s, checksum);
    return 0;
}
