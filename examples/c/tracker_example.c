/*
 * isotrack C API example: the whole per-frame pipeline through one IsotrackTracker.
 *
 *   tracker_example MODEL.safetensors FRAME.bin RADIUS
 *
 * FRAME.bin as for isotrack_example.c (examples/c/make_frame.py writes it); the frame's
 * float32 features x, y, p, rho, N give the particles' positions, pressure, density and
 * neighbor counts, as a simulation holds them. RADIUS is the particle radius (metres).
 *
 * Output (text; float64 values with %.17g, which round-trips):
 *   version <isotrack version>
 *   phi <n>        then n lines: the Zhu-Bridson phi_i
 *   phi_hat <n>    then n lines: the model's values (without the offset)
 *   truth <n_lines> <n_points>    then per line "line <k> <count>" and <count> "<x> <y>"
 *   learned <n_lines> <n_points>  likewise
 *   times <8 seconds>
 *   end
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "isotrack.h"

static int fail(const char *what, IsotrackStatus s) {
    fprintf(stderr, "%s failed: %s: %s\n", what, isotrack_status_name((int32_t)s),
            isotrack_last_error_message());
    return 1;
}

static int print_lines(IsotrackTracker *t, uint32_t which, const char *tag) {
    size_t n_points = 0, n_lines = 0;
    IsotrackStatus s = isotrack_tracker_isolines(t, which, NULL, 0, NULL, 0, &n_points, &n_lines);
    if (s != ISOTRACK_OK) return fail("isotrack_tracker_isolines (size query)", s);
    double *xy = malloc(n_points * 2 * sizeof(double) + 1);
    uint32_t *offsets = malloc(n_lines * sizeof(uint32_t) + 1);
    int rc = 1;
    if (!xy || !offsets) goto out;
    s = isotrack_tracker_isolines(t, which, xy, n_points, offsets, n_lines, &n_points, &n_lines);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_tracker_isolines", s); goto out; }
    printf("%s %zu %zu\n", tag, n_lines, n_points);
    for (size_t l = 0; l < n_lines; l++) {
        size_t a = offsets[l], b = l + 1 < n_lines ? offsets[l + 1] : n_points;
        printf("line %zu %zu\n", l, b - a);
        for (size_t p = a; p < b; p++) printf("%.17g %.17g\n", xy[2 * p], xy[2 * p + 1]);
    }
    rc = 0;
out:
    free(xy);
    free(offsets);
    return rc;
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s MODEL.safetensors FRAME.bin RADIUS\n", argv[0]);
        return 2;
    }
    int rc = 1;
    IsotrackModel *model = NULL;
    IsotrackTracker *tracker = NULL;
    float *raw = NULL, *xy = NULL, *p = NULL, *rho = NULL;
    int32_t *nb = NULL;
    double *pos = NULL, *phi = NULL, *phi_hat = NULL;
    FILE *f = NULL;
    double radius = atof(argv[3]);

    IsotrackStatus s = isotrack_model_load_file(argv[1], &model);
    if (s != ISOTRACK_OK) return fail("isotrack_model_load_file", s);
    f = fopen(argv[2], "rb");
    if (!f) { fprintf(stderr, "cannot open %s\n", argv[2]); goto done; }
    uint32_t n32, ny32, nx32;
    double grid[4]; /* R, origin_x, origin_y, dx */
    if (fread(&n32, 4, 1, f) != 1) goto done;
    size_t n = n32;
    raw = malloc(n * 5 * sizeof(float) + 1);
    pos = malloc(n * 2 * sizeof(double) + 1);
    xy = malloc(n * 2 * sizeof(float) + 1);
    p = malloc(n * sizeof(float) + 1);
    rho = malloc(n * sizeof(float) + 1);
    nb = malloc(n * sizeof(int32_t) + 1);
    phi = malloc(n * sizeof(double) + 1);
    phi_hat = malloc(n * sizeof(double) + 1);
    if (!raw || !pos || !xy || !p || !rho || !nb || !phi || !phi_hat) goto done;
    if (fread(raw, sizeof(float), n * 5, f) != n * 5) goto done;
    if (fread(pos, sizeof(double), n * 2, f) != n * 2) goto done;
    if (fread(grid, sizeof(double), 4, f) != 4) goto done;
    if (fread(&ny32, 4, 1, f) != 1 || fread(&nx32, 4, 1, f) != 1) goto done;
    for (size_t i = 0; i < n; i++) {
        xy[2 * i] = raw[5 * i];
        xy[2 * i + 1] = raw[5 * i + 1];
        p[i] = raw[5 * i + 2];
        rho[i] = raw[5 * i + 3];
        nb[i] = (int32_t)raw[5 * i + 4];
    }

    s = isotrack_tracker_new(radius, grid[0], grid[1], grid[2], grid[3], ny32, nx32, model,
                             &tracker);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_tracker_new", s); goto done; }
    s = isotrack_tracker_frame(tracker, xy, p, rho, nb, n,
                               ISOTRACK_STAGE_PHI | ISOTRACK_STAGE_TRUTH | ISOTRACK_STAGE_LEARNED,
                               phi, phi_hat);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_tracker_frame", s); goto done; }

    printf("version %s\n", isotrack_version());
    printf("phi %zu\n", n);
    for (size_t i = 0; i < n; i++) printf("%.17g\n", phi[i]);
    printf("phi_hat %zu\n", n);
    for (size_t i = 0; i < n; i++) printf("%.17g\n", phi_hat[i]);
    if (print_lines(tracker, ISOTRACK_STAGE_TRUTH, "truth")) goto done;
    if (print_lines(tracker, ISOTRACK_STAGE_LEARNED, "learned")) goto done;
    double times[ISOTRACK_TRACKER_TIMES];
    s = isotrack_tracker_times(tracker, times);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_tracker_times", s); goto done; }
    printf("times");
    for (int k = 0; k < ISOTRACK_TRACKER_TIMES; k++) printf(" %.6g", times[k]);
    printf("\nend\n");
    rc = 0;

done:
    if (f) fclose(f);
    free(raw);
    free(pos);
    free(xy);
    free(p);
    free(rho);
    free(nb);
    free(phi);
    free(phi_hat);
    isotrack_tracker_free(tracker);
    isotrack_model_free(model);
    return rc;
}
