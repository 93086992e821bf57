/*
 * Timings through the isotrack C API.
 *
 *   bench MODEL.safetensors REPEATS FRAME.bin [FRAME.bin ...]
 *
 * Prints, as "key value" pairs on one line per measurement (medians over REPEATS runs,
 * microseconds):
 *   load n_bytes=<B> load_buffer_us=<t>                 model load from a memory buffer
 *   frame n=<N> ny=<ny> nx=<nx> predict_us=... reconstruct_us=... isolines_us=...
 *         learned_total_us=... zb_grid_us=...
 * learned_total = predict + reconstruct (with the model offset) + isolines (size query
 * and fill, i.e. both calls of the two-call pattern); zb_grid is the ground-truth
 * Zhu-Bridson grid for comparison. Frame files: see isotrack_example.c.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "isotrack.h"

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e6 + (double)ts.tv_nsec * 1e-3;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n) {
    qsort(v, (size_t)n, sizeof(double), cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static void die(const char *what, IsotrackStatus s) {
    fprintf(stderr, "%s: %s: %s\n", what, isotrack_status_name((int32_t)s),
            isotrack_last_error_message());
    exit(1);
}

static unsigned char *read_all(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(1);
    }
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *buf = malloc((size_t)size + 1);
    if (!buf || fread(buf, 1, (size_t)size, f) != (size_t)size) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(1);
    }
    fclose(f);
    *len = (size_t)size;
    return buf;
}

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s MODEL.safetensors REPEATS FRAME.bin [FRAME.bin ...]\n", argv[0]);
        return 2;
    }
    int reps = atoi(argv[2]);
    if (reps < 1) reps = 1;
    double *t = malloc(sizeof(double) * (size_t)reps * 5);
    double *t_pred = t, *t_rec = t + reps, *t_iso = t + 2 * reps, *t_tot = t + 3 * reps,
           *t_zb = t + 4 * reps;

    size_t model_len;
    unsigned char *model_bytes = read_all(argv[1], &model_len);
    IsotrackModel *model = NULL;
    int load_reps = reps < 50 ? 50 : reps;
    double *t_load = malloc(sizeof(double) * (size_t)load_reps);
    for (int r = 0; r < load_reps; r++) {
        IsotrackModel *m = NULL;
        double t0 = now_us();
        IsotrackStatus s = isotrack_model_load_buffer(model_bytes, model_len, &m);
        t_load[r] = now_us() - t0;
        if (s != ISOTRACK_OK) die("isotrack_model_load_buffer", s);
        if (model) isotrack_model_free(model);
        model = m;
    }
    printf("load n_bytes=%zu load_buffer_us=%.2f\n", model_len, median(t_load, load_reps));
    free(t_load);
    free(model_bytes);
    if (isotrack_model_n_features(model) != 5) {
        fprintf(stderr, "bench expects a model on x, y, p, rho, N\n");
        return 1;
    }
    double offset = isotrack_model_offset(model);

    for (int a = 3; a < argc; a++) {
        size_t len;
        unsigned char *buf = read_all(argv[a], &len);
        uint32_t n32, ny32, nx32;
        memcpy(&n32, buf, 4);
        size_t n = n32, at = 4;
        float *feat = malloc(n * 5 * sizeof(float) + 1);
        double *pos = malloc(n * 2 * sizeof(double) + 1);
        double grid[4];
        if (len < 4 + n * 20 + n * 16 + 40) {
            fprintf(stderr, "%s: truncated frame file\n", argv[a]);
            return 1;
        }
        memcpy(feat, buf + at, n * 20);
        at += n * 20;
        memcpy(pos, buf + at, n * 16);
        at += n * 16;
        memcpy(grid, buf + at, 32);
        at += 32;
        memcpy(&ny32, buf + at, 4);
        memcpy(&nx32, buf + at + 4, 4);
        free(buf);
        size_t ny = ny32, nx = nx32;
        float *phi32 = malloc(n * sizeof(float) + 1);
        double *phi = malloc(n * sizeof(double) + 1);
        double *field = malloc(ny * nx * sizeof(double));
        size_t cap_p = 0, cap_l = 0;
        double *xy = NULL;
        uint32_t *offs = NULL;
        IsotrackStatus s;
        for (int r = -1; r < reps; r++) { /* r = -1: warm-up */
            double t0 = now_us();
            s = isotrack_model_predict(model, feat, n, phi32);
            if (s != ISOTRACK_OK) die("predict", s);
            for (size_t i = 0; i < n; i++) phi[i] = (double)phi32[i];
            double t1 = now_us();
            s = isotrack_reconstruct_grid(pos, n, phi, grid[0], offset, grid[1], grid[2], grid[3],
                                          ny, nx, field);
            if (s != ISOTRACK_OK) die("reconstruct", s);
            double t2 = now_us();
            size_t np, nl;
            s = isotrack_isolines(field, ny, nx, grid[1], grid[2], grid[3], 0.0, NULL, 0, NULL, 0,
                                  &np, &nl);
            if (s != ISOTRACK_OK) die("isolines query", s);
            if (np > cap_p || nl > cap_l) { /* grow outside the timed steady state */
                cap_p = np * 2;
                cap_l = nl * 2 + 1;
                free(xy);
                free(offs);
                xy = malloc(cap_p * 2 * sizeof(double));
                offs = malloc(cap_l * sizeof(uint32_t));
            }
            s = isotrack_isolines(field, ny, nx, grid[1], grid[2], grid[3], 0.0, xy, cap_p, offs,
                                  cap_l, &np, &nl);
            if (s != ISOTRACK_OK) die("isolines", s);
            double t3 = now_us();
            /* Default particle radius r = d/2 with R = 2d, i.e. r = R/4. */
            s = isotrack_zhu_bridson_grid(pos, n, 0.25 * grid[0], grid[0], grid[1], grid[2],
                                          grid[3], ny, nx, field);
            if (s != ISOTRACK_OK) die("zhu_bridson_grid", s);
            double t4 = now_us();
            if (r >= 0) {
                t_pred[r] = t1 - t0;
                t_rec[r] = t2 - t1;
                t_iso[r] = t3 - t2;
                t_tot[r] = t3 - t0;
                t_zb[r] = t4 - t3;
            }
        }
        printf("frame n=%zu ny=%zu nx=%zu predict_us=%.1f reconstruct_us=%.1f isolines_us=%.1f "
               "learned_total_us=%.1f zb_grid_us=%.1f\n",
               n, ny, nx, median(t_pred, reps), median(t_rec, reps), median(t_iso, reps),
               median(t_tot, reps), median(t_zb, reps));
        free(feat);
        free(pos);
        free(phi32);
        free(phi);
        free(field);
        free(xy);
        free(offs);
    }
    isotrack_model_free(model);
    free(t);
    return 0;
}
