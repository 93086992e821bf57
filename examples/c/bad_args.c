/*
 * Checks that the isotrack C API rejects bad arguments with the documented status codes,
 * keeps error messages per thread, and lets threads share one model.
 *
 *   bad_args MODEL.safetensors
 *
 * Prints one "ok <check>" line per passing check and exits 0, or prints "FAIL ..." lines
 * and exits 1.
 */
#define _GNU_SOURCE /* memmem */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "isotrack.h"

static int failures = 0;

static void expect(const char *what, IsotrackStatus got, IsotrackStatus want) {
    if (got == want) {
        printf("ok %s\n", what);
    } else {
        printf("FAIL %s: got %s, want %s (%s)\n", what, isotrack_status_name((int32_t)got),
               isotrack_status_name((int32_t)want), isotrack_last_error_message());
        failures++;
    }
}

static void check(const char *what, int cond) {
    if (cond) {
        printf("ok %s\n", what);
    } else {
        printf("FAIL %s\n", what);
        failures++;
    }
}

static unsigned char *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *buf = malloc((size_t)size + 1);
    if (buf && fread(buf, 1, (size_t)size, f) != (size_t)size) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    *len = (size_t)size;
    return buf;
}

#define OX 0.47
#define OY 0.47
#define DX 0.01
#define N_ROWS 1024
#define N_THREADS 4

typedef struct {
    const IsotrackModel *model;
    const float *features;
    float out[N_ROWS];
    IsotrackStatus status;
    char message[256];
} Job;

static void *worker(void *arg) {
    Job *job = arg;
    job->status = ISOTRACK_OK;
    for (int rep = 0; rep < 5 && job->status == ISOTRACK_OK; rep++)
        job->status = isotrack_model_predict(job->model, job->features, N_ROWS, job->out);
    /* A failure on this thread must not touch the main thread's message. */
    isotrack_model_predict(NULL, job->features, N_ROWS, job->out);
    snprintf(job->message, sizeof job->message, "%s", isotrack_last_error_message());
    return NULL;
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s MODEL.safetensors\n", argv[0]);
        return 2;
    }
    check("version is set", strlen(isotrack_version()) > 0);

    /* ---- model loading ---- */
    IsotrackModel *model = (IsotrackModel *)0x1;
    expect("load_file NULL path", isotrack_model_load_file(NULL, &model), ISOTRACK_ERR_NULL_POINTER);
    check("load_file failure sets *out = NULL", model == NULL);
    expect("load_file NULL out", isotrack_model_load_file(argv[1], NULL), ISOTRACK_ERR_NULL_POINTER);
    expect("load_file missing file", isotrack_model_load_file("/nonexistent/m.safetensors", &model),
           ISOTRACK_ERR_IO);
    check("error message names the file",
          strstr(isotrack_last_error_message(), "/nonexistent/m.safetensors") != NULL);

    size_t len = 0;
    unsigned char *bytes = read_file(argv[1], &len);
    if (!bytes) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }
    expect("load_buffer NULL data", isotrack_model_load_buffer(NULL, len, &model),
           ISOTRACK_ERR_NULL_POINTER);
    expect("load_buffer NULL out", isotrack_model_load_buffer(bytes, len, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    expect("load_buffer zero length", isotrack_model_load_buffer(bytes, 0, &model),
           ISOTRACK_ERR_MODEL);
    expect("load_buffer truncated", isotrack_model_load_buffer(bytes, len / 2, &model),
           ISOTRACK_ERR_MODEL);
    unsigned char *corrupt = malloc(len);
    memcpy(corrupt, bytes, len);
    memset(corrupt + 8, '{', 16); /* scribble over the JSON header */
    expect("load_buffer corrupt header", isotrack_model_load_buffer(corrupt, len, &model),
           ISOTRACK_ERR_MODEL);
    check("corrupt load leaves *out NULL", model == NULL);
    memcpy(corrupt, bytes, len);
    char *fmt = memmem(corrupt, len, "isotrack-model", 14);
    if (fmt) fmt[0] = 'X'; /* wrong format tag */
    expect("load_buffer wrong format tag", isotrack_model_load_buffer(corrupt, len, &model),
           fmt ? ISOTRACK_ERR_MODEL : ISOTRACK_OK);
    free(corrupt);
    expect("load_file directory", isotrack_model_load_file("/", &model), ISOTRACK_ERR_IO);
    expect("load_buffer valid", isotrack_model_load_buffer(bytes, len, &model), ISOTRACK_OK);
    free(bytes);
    if (!model) return 1;

    check("n_features(NULL) == 0", isotrack_model_n_features(NULL) == 0);
    check("offset(NULL) is NaN", isnan(isotrack_model_offset(NULL)));
    check("feature_name(NULL) is NULL", isotrack_model_feature_name(NULL, 0) == NULL);
    size_t k = isotrack_model_n_features(model);
    check("feature_name out of range is NULL", isotrack_model_feature_name(model, k) == NULL);

    /* ---- predict ---- */
    float *features = malloc(N_ROWS * k * sizeof(float));
    for (size_t i = 0; i < N_ROWS * k; i++) features[i] = (float)((i * 7919) % 1000) / 1000.0f;
    float out[N_ROWS];
    expect("predict NULL model", isotrack_model_predict(NULL, features, 4, out),
           ISOTRACK_ERR_NULL_POINTER);
    expect("predict NULL features", isotrack_model_predict(model, NULL, 4, out),
           ISOTRACK_ERR_NULL_POINTER);
    expect("predict NULL out", isotrack_model_predict(model, features, 4, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    expect("predict zero rows (NULLs allowed)", isotrack_model_predict(model, NULL, 0, NULL),
           ISOTRACK_OK);
    expect("predict huge n_rows", isotrack_model_predict(model, features, SIZE_MAX / 2, out),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("predict out overlaps features",
           isotrack_model_predict(model, features, 4, features + 1), ISOTRACK_ERR_INVALID_ARGUMENT);
    features[3] = NAN;
    expect("predict NaN feature", isotrack_model_predict(model, features, 4, out),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    features[3] = 0.5f;
    expect("predict valid", isotrack_model_predict(model, features, N_ROWS, out), ISOTRACK_OK);

    /* ---- grids: three particles, an 8 x 8 grid around them ---- */
    double pos[6] = {0.5, 0.5, 0.52, 0.5, 0.5, 0.52};
    double phi[3] = {-0.01, -0.01, -0.01};
    double field[64];
    expect("zb NULL positions", isotrack_zhu_bridson_grid(NULL, 3, 0.01, 0.04, OX, OY, DX, 8, 8, field),
           ISOTRACK_ERR_NULL_POINTER);
    expect("zb NULL out", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, 8, 8, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    expect("zb zero ny", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, 0, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb zero nx", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, 8, 0, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb huge grid", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, 100000, 100000, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb ny*nx overflows", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, SIZE_MAX, 2, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb n*2 overflows", isotrack_zhu_bridson_grid(pos, SIZE_MAX / 2 + 1, 0.01, 0.04, OX, OY, DX, 8, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb dx = 0", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, 0.0, 8, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb R < 0", isotrack_zhu_bridson_grid(pos, 3, 0.01, -1.0, OX, OY, DX, 8, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb NaN origin", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, NAN, OY, DX, 8, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("zb no particles", isotrack_zhu_bridson_grid(NULL, 0, 0.01, 0.04, OX, OY, DX, 8, 8, field),
           ISOTRACK_OK);
    check("zb no particles gives +R", field[0] == 0.04 && field[63] == 0.04);
    expect("zb valid", isotrack_zhu_bridson_grid(pos, 3, 0.01, 0.04, OX, OY, DX, 8, 8, field),
           ISOTRACK_OK);
    double zb[64];
    memcpy(zb, field, sizeof zb);
    expect("reconstruct NULL phi",
           isotrack_reconstruct_grid(pos, 3, NULL, 0.04, 0.0, OX, OY, DX, 8, 8, field),
           ISOTRACK_ERR_NULL_POINTER);
    expect("reconstruct zero grid",
           isotrack_reconstruct_grid(pos, 3, phi, 0.04, 0.0, OX, OY, DX, 0, 0, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("reconstruct NaN offset",
           isotrack_reconstruct_grid(pos, 3, phi, 0.04, NAN, OX, OY, DX, 8, 8, field),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("reconstruct valid",
           isotrack_reconstruct_grid(pos, 3, phi, 0.04, 0.0, OX, OY, DX, 8, 8, field), ISOTRACK_OK);
    check("reconstruct with phi = -r equals ZB", memcmp(zb, field, sizeof zb) == 0);

    /* ---- isolines ---- */
    size_t np = 99, nl = 99;
    expect("isolines NULL field",
           isotrack_isolines(NULL, 8, 8, OX, OY, DX, 0.0, NULL, 0, NULL, 0, &np, &nl),
           ISOTRACK_ERR_NULL_POINTER);
    expect("isolines NULL n_points",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, NULL, 0, NULL, 0, NULL, &nl),
           ISOTRACK_ERR_NULL_POINTER);
    expect("isolines zero grid",
           isotrack_isolines(field, 0, 8, OX, OY, DX, 0.0, NULL, 0, NULL, 0, &np, &nl),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("isolines huge grid",
           isotrack_isolines(field, 1u << 20, 1u << 20, OX, OY, DX, 0.0, NULL, 0, NULL, 0, &np, &nl),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("isolines NaN level",
           isotrack_isolines(field, 8, 8, OX, OY, DX, NAN, NULL, 0, NULL, 0, &np, &nl),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("isolines size query",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, NULL, 0, NULL, 0, &np, &nl), ISOTRACK_OK);
    check("isolines found one closed loop", nl == 1 && np >= 4);
    size_t want_p = np, want_l = nl;
    double *xy = malloc(2 * want_p * sizeof(double));
    uint32_t *offs = malloc(want_l * sizeof(uint32_t));
    np = nl = 0;
    expect("isolines points buffer too small",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, xy, want_p - 1, offs, want_l, &np, &nl),
           ISOTRACK_ERR_BUFFER_TOO_SMALL);
    check("too small still reports the sizes", np == want_p && nl == want_l);
    expect("isolines lines buffer too small",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, xy, want_p, offs, 0, &np, &nl),
           ISOTRACK_ERR_BUFFER_TOO_SMALL);
    expect("isolines NULL buffer with capacity",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, NULL, want_p, offs, want_l, &np, &nl),
           ISOTRACK_ERR_NULL_POINTER);
    expect("isolines fill",
           isotrack_isolines(field, 8, 8, OX, OY, DX, 0.0, xy, want_p, offs, want_l, &np, &nl),
           ISOTRACK_OK);
    check("closed loop repeats its first point",
          offs[0] == 0 && xy[0] == xy[2 * (np - 1)] && xy[1] == xy[2 * (np - 1) + 1]);
    free(xy);
    free(offs);

    /* ---- threads: one shared model, per-thread error messages ---- */
    float reference[N_ROWS];
    isotrack_model_predict(model, features, N_ROWS, reference);
    isotrack_model_predict(model, NULL, 1, reference + 0); /* main-thread error */
    char main_msg[256];
    snprintf(main_msg, sizeof main_msg, "%s", isotrack_last_error_message());
    isotrack_model_predict(model, features, N_ROWS, reference);
    static Job jobs[N_THREADS];
    pthread_t tid[N_THREADS];
    for (int t = 0; t < N_THREADS; t++) {
        jobs[t].model = model;
        jobs[t].features = features;
        pthread_create(&tid[t], NULL, worker, &jobs[t]);
    }
    int same = 1, msgs = 1;
    for (int t = 0; t < N_THREADS; t++) {
        pthread_join(tid[t], NULL);
        same &= jobs[t].status == ISOTRACK_OK && memcmp(jobs[t].out, reference, sizeof reference) == 0;
        msgs &= strstr(jobs[t].message, "model") != NULL;
    }
    check("threads sharing a model agree with the main thread", same);
    check("worker threads saw their own error", msgs);
    check("main thread's error message unchanged",
          strcmp(main_msg, isotrack_last_error_message()) == 0 && strstr(main_msg, "features"));

    /* ---- the tracker ---- */
    IsotrackTracker *tr = (IsotrackTracker *)1;
    expect("tracker_new NULL out", isotrack_tracker_new(0.01, 0.04, 0, 0, DX, 8, 8, NULL, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    expect("tracker_new R = 0", isotrack_tracker_new(0.01, 0.0, 0, 0, DX, 8, 8, NULL, &tr),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    check("tracker_new failure leaves *out NULL", tr == NULL);
    expect("tracker_new zero grid", isotrack_tracker_new(0.01, 0.04, 0, 0, DX, 0, 8, NULL, &tr),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("tracker_new without a model", isotrack_tracker_new(0.01, 0.04, 0, 0, DX, 40, 40, NULL,
                                                               &tr), ISOTRACK_OK);
    float txy[8] = {0.1f, 0.1f, 0.11f, 0.1f, 0.1f, 0.11f, 0.11f, 0.11f};
    float tp[4] = {0}, trho[4] = {1000, 1000, 1000, 1000};
    int32_t tnb[4] = {3, 3, 3, 3};
    double tphi[4];
    expect("tracker_frame NULL tracker",
           isotrack_tracker_frame(NULL, txy, tp, trho, tnb, 4, ISOTRACK_STAGE_PHI, tphi, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    expect("tracker_frame unknown stage bit",
           isotrack_tracker_frame(tr, txy, tp, trho, tnb, 4, 8, tphi, NULL),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("tracker_frame learned without a model",
           isotrack_tracker_frame(tr, txy, tp, trho, tnb, 4, ISOTRACK_STAGE_LEARNED, NULL, NULL),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("tracker_frame NULL density",
           isotrack_tracker_frame(tr, txy, tp, NULL, tnb, 4, ISOTRACK_STAGE_PHI, tphi, NULL),
           ISOTRACK_ERR_NULL_POINTER);
    float tnan[8] = {0.1f, NAN, 0.11f, 0.1f, 0.1f, 0.11f, 0.11f, 0.11f};
    expect("tracker_frame NaN position",
           isotrack_tracker_frame(tr, tnan, tp, trho, tnb, 4, ISOTRACK_STAGE_PHI, tphi, NULL),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("tracker_frame truth", isotrack_tracker_frame(tr, txy, tp, trho, tnb, 4,
                                                         ISOTRACK_STAGE_PHI | ISOTRACK_STAGE_TRUTH,
                                                         tphi, NULL), ISOTRACK_OK);
    check("tracker phi of a 4-particle block is negative", tphi[0] < 0 && tphi[3] < 0);
    size_t tnp = 0, tnl = 0;
    expect("tracker_isolines truth size query",
           isotrack_tracker_isolines(tr, ISOTRACK_STAGE_TRUTH, NULL, 0, NULL, 0, &tnp, &tnl),
           ISOTRACK_OK);
    check("tracker truth isoline is one closed loop", tnl == 1 && tnp > 4);
    expect("tracker_isolines of a stage that did not run",
           isotrack_tracker_isolines(tr, ISOTRACK_STAGE_LEARNED, NULL, 0, NULL, 0, &tnp, &tnl),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    expect("tracker_isolines bad which",
           isotrack_tracker_isolines(tr, 3, NULL, 0, NULL, 0, &tnp, &tnl),
           ISOTRACK_ERR_INVALID_ARGUMENT);
    double tiny_xy[2];
    uint32_t tiny_off[1];
    expect("tracker_isolines buffer too small",
           isotrack_tracker_isolines(tr, ISOTRACK_STAGE_TRUTH, tiny_xy, 1, tiny_off, 1, &tnp, &tnl),
           ISOTRACK_ERR_BUFFER_TOO_SMALL);
    double ttimes[ISOTRACK_TRACKER_TIMES];
    expect("tracker_times", isotrack_tracker_times(tr, ttimes), ISOTRACK_OK);
    expect("tracker_times NULL out", isotrack_tracker_times(tr, NULL), ISOTRACK_ERR_NULL_POINTER);
    isotrack_tracker_free(tr);
    isotrack_tracker_free(NULL);

    free(features);
    isotrack_model_free(model);
    isotrack_model_free(NULL);
    if (failures) {
        printf("%d check(s) failed\n", failures);
        return 1;
    }
    printf("all checks passed\n");
    return 0;
}
