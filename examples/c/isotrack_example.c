/*
 * isotrack C API example: learned isolines of one simulation frame.
 *
 *   isotrack_example MODEL.safetensors FRAME.bin
 *
 * FRAME.bin layout (little-endian, packed, no padding; examples/c/make_frame.py writes it):
 *   uint32  n                      number of particles
 *   float32 features[n][5]         x, y, p, rho, N per particle (the canonical order)
 *   float64 positions[n][2]        x, y (metres)
 *   float64 R                      Zhu-Bridson kernel radius (metres)
 *   float64 origin_x, origin_y     grid origin (metres)
 *   float64 dx                     grid spacing (metres)
 *   uint32  ny, nx                 grid shape (nodes)
 *
 * Output (text, one record per line; float32 values with %.9g and float64 values with
 * %.17g, both of which round-trip exactly):
 *   version <isotrack version>
 *   model <n_features> <offset_c>
 *   predictions <n>
 *   <phi_0> ... one per line
 *   isolines <n_lines> <n_points>
 *   line <k> <count>  followed by <count> lines "<x> <y>"
 *   end
 *
 * Build: gcc -O2 -I crates/isotrack-capi/include examples/c/isotrack_example.c \
 *            -L target/release -l:libisotrack_capi.a -lm -lpthread -ldl -o isotrack_example
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "isotrack.h"

static const char *CANONICAL[5] = {"x", "y", "p", "rho", "N"};

static int fail(const char *what, IsotrackStatus s) {
    fprintf(stderr, "%s failed: %s: %s\n", what, isotrack_status_name((int32_t)s),
            isotrack_last_error_message());
    return 1;
}

static int read_exact(FILE *f, void *dst, size_t size, size_t count, const char *what) {
    if (count == 0) return 0;
    if (fread(dst, size, count, f) != count) {
        fprintf(stderr, "frame file truncated while reading %s\n", what);
        return 1;
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s MODEL.safetensors FRAME.bin\n", argv[0]);
        return 2;
    }
    int rc = 1;
    IsotrackModel *model = NULL;
    float *raw = NULL, *features = NULL, *phi32 = NULL;
    double *pos = NULL, *phi = NULL, *field = NULL, *xy = NULL;
    uint32_t *offsets = NULL;
    FILE *f = NULL;

    IsotrackStatus s = isotrack_model_load_file(argv[1], &model);
    if (s != ISOTRACK_OK) return fail("isotrack_model_load_file", s);
    size_t k = isotrack_model_n_features(model);
    double offset = isotrack_model_offset(model);

    f = fopen(argv[2], "rb");
    if (!f) {
        fprintf(stderr, "cannot open %s\n", argv[2]);
        goto done;
    }
    uint32_t n32, ny32, nx32;
    double grid[4]; /* R, origin_x, origin_y, dx */
    if (read_exact(f, &n32, 4, 1, "n")) goto done;
    size_t n = n32;
    raw = malloc(n * 5 * sizeof(float) + 1);
    features = malloc(n * k * sizeof(float) + 1);
    phi32 = malloc(n * sizeof(float) + 1);
    pos = malloc(n * 2 * sizeof(double) + 1);
    phi = malloc(n * sizeof(double) + 1);
    if (!raw || !features || !phi32 || !pos || !phi) goto done;
    if (read_exact(f, raw, sizeof(float), n * 5, "features")) goto done;
    if (read_exact(f, pos, sizeof(double), n * 2, "positions")) goto done;
    if (read_exact(f, grid, sizeof(double), 4, "grid")) goto done;
    if (read_exact(f, &ny32, 4, 1, "ny") || read_exact(f, &nx32, 4, 1, "nx")) goto done;
    size_t ny = ny32, nx = nx32;

    /* The model says which columns it takes, in which order. */
    for (size_t c = 0; c < k; c++) {
        const char *name = isotrack_model_feature_name(model, c);
        int src = -1;
        for (int j = 0; j < 5; j++)
            if (name && strcmp(name, CANONICAL[j]) == 0) src = j;
        if (src < 0) {
            fprintf(stderr, "model feature %zu (%s) is not in the frame\n", c, name ? name : "?");
            goto done;
        }
        for (size_t i = 0; i < n; i++) features[i * k + c] = raw[i * 5 + (size_t)src];
    }

    s = isotrack_model_predict(model, features, n, phi32);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_model_predict", s); goto done; }
    for (size_t i = 0; i < n; i++) phi[i] = (double)phi32[i];

    field = malloc(ny * nx * sizeof(double) + 1);
    if (!field) goto done;
    s = isotrack_reconstruct_grid(pos, n, phi, grid[0], offset, grid[1], grid[2], grid[3], ny, nx,
                                  field);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_reconstruct_grid", s); goto done; }

    /* Two-call isolines: query the sizes, allocate, fill. */
    size_t n_points = 0, n_lines = 0;
    s = isotrack_isolines(field, ny, nx, grid[1], grid[2], grid[3], 0.0, NULL, 0, NULL, 0,
                          &n_points, &n_lines);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_isolines (size query)", s); goto done; }
    xy = malloc(n_points * 2 * sizeof(double) + 1);
    offsets = malloc(n_lines * sizeof(uint32_t) + 1);
    if (!xy || !offsets) goto done;
    s = isotrack_isolines(field, ny, nx, grid[1], grid[2], grid[3], 0.0, xy, n_points, offsets,
                          n_lines, &n_points, &n_lines);
    if (s != ISOTRACK_OK) { rc = fail("isotrack_isolines", s); goto done; }

    printf("version %s\n", isotrack_version());
    printf("model %zu %.17g\n", k, offset);
    printf("predictions %zu\n", n);
    for (size_t i = 0; i < n; i++) printf("%.9g\n", (double)phi32[i]);
    printf("isolines %zu %zu\n", n_lines, n_points);
    for (size_t l = 0; l < n_lines; l++) {
        size_t a = offsets[l], b = l + 1 < n_lines ? offsets[l + 1] : n_points;
        printf("line %zu %zu\n", l, b - a);
        for (size_t p = a; p < b; p++) printf("%.17g %.17g\n", xy[2 * p], xy[2 * p + 1]);
    }
    printf("end\n");
    rc = 0;

done:
    if (f) fclose(f);
    free(raw);
    free(features);
    free(phi32);
    free(pos);
    free(phi);
    free(field);
    free(xy);
    free(offsets);
    isotrack_model_free(model);
    return rc;
}
