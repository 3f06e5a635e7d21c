/* Linear blend skinning of a block of frames, fused: the optional compiled kernel of mhr_cli/skinning.py.
 *
 * It performs exactly the floating-point operations of SkinningPlan's numpy path, in the same order,
 * so that both paths give the same bytes (tests/test_skinning_kernel.py):
 *   M[i][b] = ((0 + w_0 T_0[i][b]) + w_1 T_1[i][b]) + ...  over the skin row's stored non-zeros (scipy's csr_matvecs)
 *   d[c]    = ((t_0[c] + t_1[c]) + t_2[c])                the offset terms in their order, float32 ones widened
 *   x[c]    = x0[c] + d[c]                                (or x0 alone without offsets)
 *   v[i]    = ((M[i][3] + M[i][0] x[0]) + M[i][1] x[1]) + M[i][2] x[2], rounded to float32
 * Each lane of a vector operation is one IEEE multiply or add, so vectors change nothing but the speed;
 * built with -ffp-contract=off: no fused multiply-adds, which would round differently. Called through
 * ctypes, which releases the GIL, so threads evaluating blocks run side by side.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { TILE = 64 }; /* vertices in a tile */

/* four doubles: one column of a transform (rows 0-2, and a fourth lane that is never stored) */
typedef double column __attribute__((vector_size(32), aligned(8)));

/* One offset term into a tile's d (frames, TILE * 3): rows [row0, row0 + n) of a (rows, cols) array,
 * along its frames (cols > 1) or one column for every frame; the first term is copied, later ones added. */
#define ADD_TERM(NAME, TYPE)                                                                              \
    static void NAME(double *x, const TYPE *data, int64_t cols, int64_t row0, int64_t n, int64_t frames, \
                     int first)                                                                          \
    {                                                                                                    \
        for (int64_t k = 0; k < n; ++k) {                                                                \
            const TYPE *r = data + (row0 + k) * cols;                                                    \
            double *d = x + k;                                                                           \
            if (cols > 1 && first) {                                                                     \
                for (int64_t f = 0; f < frames; ++f) d[f * TILE * 3] = (double)r[f];                     \
            } else if (cols > 1) {                                                                       \
                for (int64_t f = 0; f < frames; ++f) d[f * TILE * 3] += (double)r[f];                    \
            } else if (first) {                                                                          \
                for (int64_t f = 0; f < frames; ++f) d[f * TILE * 3] = (double)r[0];                     \
            } else {                                                                                     \
                for (int64_t f = 0; f < frames; ++f) d[f * TILE * 3] += (double)r[0];                   \
            }                                                                                            \
        }                                                                                                \
    }
ADD_TERM(add_term_f64, double)
ADD_TERM(add_term_f32, float)

/* Returns how many output values are not within ±limit (NaN included; 0 when all are), or -1 when out
 * of memory. */
__attribute__((target_clones("avx2", "default")))
int64_t mhr_skin_frames(int64_t frames, int64_t vertices, int64_t joints,
                     const int64_t *indptr, const int64_t *indices, const double *weights,
                     const double *transforms, /* (frames, joints, rows, 4): world·bind⁻¹, rows 3 or 4 */
                     int64_t rows,
                     double *scratch,          /* (frames, joints, 4, 4): the transforms column-major */
                     const double *rest,       /* (vertices, 3) */
                     int64_t terms,            /* offset terms: (3 * vertices, stride) columns each */
                     const void *const *term_data,
                     const int64_t *term_columns, /* a term's frames; 1: one column every frame shares */
                     const int64_t *term_f32,    /* 1: float32 values, 0: float64 */
                     double limit,
                     float *out)               /* (frames, vertices, 3) */
{
    /* Vertex tiles outermost: a tile's rest positions for every frame of the block are gathered first,
     * reading the offset rows along their frames (contiguous), then each frame is skinned. */
    int64_t beyond = 0;
    double *x = malloc(sizeof(double) * (size_t)(frames * TILE * 3));
    if (x == NULL) {
        return -1;
    }
    for (int64_t f = 0; f < frames; ++f) {
        for (int64_t j = 0; j < joints; ++j) {
            const double *t = transforms + (f * joints + j) * rows * 4;
            double *a = scratch + (f * joints + j) * 16;
            for (int b = 0; b < 4; ++b) {
                for (int i = 0; i < 3; ++i) {
                    a[4 * b + i] = t[4 * i + b];
                }
                a[4 * b + 3] = 0.0;
            }
        }
    }
    for (int64_t v0 = 0; v0 < vertices; v0 += TILE) {
        const int64_t v1 = v0 + TILE < vertices ? v0 + TILE : vertices;
        const int64_t n = 3 * (v1 - v0);
        if (terms == 0) {
            for (int64_t f = 0; f < frames; ++f) {
                memcpy(x + f * TILE * 3, rest + 3 * v0, sizeof(double) * (size_t)n);
            }
        }
        for (int64_t t = 0; t < terms; ++t) {  /* d = t_0, then d += t_1, ... */
            if (term_f32[t]) {
                add_term_f32(x, (const float *)term_data[t], term_columns[t], 3 * v0, n, frames, t == 0);
            } else {
                add_term_f64(x, (const double *)term_data[t], term_columns[t], 3 * v0, n, frames, t == 0);
            }
        }
        if (terms > 0) {  /* x = x0 + d */
            for (int64_t f = 0; f < frames; ++f) {
                for (int64_t k = 0; k < n; ++k) {
                    x[f * TILE * 3 + k] = rest[3 * v0 + k] + x[f * TILE * 3 + k];
                }
            }
        }
        for (int64_t f = 0; f < frames; ++f) {
            const double *A = scratch + f * joints * 16;
            const double *xf = x + f * TILE * 3 - 3 * v0;
            float *o = out + f * vertices * 3;
            for (int64_t v = v0; v < v1; ++v) {
                column m0 = {0.0, 0.0, 0.0, 0.0}, m1 = m0, m2 = m0, m3 = m0;
                for (int64_t p = indptr[v]; p < indptr[v + 1]; ++p) {
                    const double w = weights[p];
                    const column *a = (const column *)(A + indices[p] * 16);
                    m0 += w * a[0];
                    m1 += w * a[1];
                    m2 += w * a[2];
                    m3 += w * a[3];
                }
                column acc = m3;
                acc += m0 * xf[3 * v];
                acc += m1 * xf[3 * v + 1];
                acc += m2 * xf[3 * v + 2];
                for (int i = 0; i < 3; ++i) {
                    const float value = (float)acc[i];
                    o[3 * v + i] = value;
                    beyond += !(value <= limit && value >= -limit);  /* NaN counts */
                }
            }
        }
    }
    free(x);
    return beyond;
}

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_skin_kernel",
    "Compiled skinning kernel; its function is called through ctypes (see mhr_cli/skinning.py).", -1, NULL,
};

PyMODINIT_FUNC PyInit__skin_kernel(void) { return PyModule_Create(&kernel_module); }
