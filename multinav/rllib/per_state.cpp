// The per-automaton-state layer of the deep level's Q-nets, z = relu(x @ W[g] + b[g]) for every run of rows that
// selects kernel g, forward and backward, in one call for all (member, automaton state) runs.
//
// Why not torch: its grouped matmul on CPU is a loop of ATen matmuls (one dispatch, views and a host read of the
// offsets per group, ~4 us each), and it needs the selected kernels gathered into a new tensor first (a copy of every
// kernel a run uses, each pass). Here the kernels are read in place and each run is a register-blocked loop, so a
// pass costs about its FLOPs. Measurements: multinav/rllib/per_state.py.
//
// Layout (row-major float32, contiguous): x [R, in], kernels [T, in, out], bias [T, out], z [R, out]; run i covers
// rows [ends[i-1], ends[i]) (ends[-1] = 0) and uses kernel groups[i]. Each run is computed on its own, in a fixed
// order: the result of a run does not depend on the other runs (a member's rows give the same floats alone or
// batched with other members).
#include <stdint.h>
#include <string.h>
#include <vector>

namespace {

constexpr int VW = 16;  // floats per vector: one AVX-512 register (GCC/Clang split it where vectors are narrower)
typedef float vf __attribute__((vector_size(VW * sizeof(float))));

inline vf load(const float* p) { vf v; memcpy(&v, p, sizeof v); return v; }
inline void store(float* p, vf v) { memcpy(p, &v, sizeof v); }

// C[R x CV*VW] (+)= A[R x K] @ B[K x CV*VW]; A(r, k) = A[r*ar + k*ak], B row k at B + k*ldb, C row r at C + r*ldc.
template <int R, int CV>
inline void micro(int64_t K, const float* A, int64_t ar, int64_t ak, const float* B, int64_t ldb, float* C,
                  int64_t ldc, bool accumulate) {
  vf c[R][CV];
  for (int r = 0; r < R; r++)
    for (int v = 0; v < CV; v++) c[r][v] = accumulate ? load(C + r * ldc + v * VW) : vf{};
  for (int64_t k = 0; k < K; k++) {
    vf b[CV];
    for (int v = 0; v < CV; v++) b[v] = load(B + k * ldb + v * VW);
    for (int r = 0; r < R; r++) {
      vf a = vf{} + A[r * ar + k * ak];
      for (int v = 0; v < CV; v++) c[r][v] += a * b[v];
    }
  }
  for (int r = 0; r < R; r++)
    for (int v = 0; v < CV; v++) store(C + r * ldc + v * VW, c[r][v]);
}

template <int CV>
inline void rows_of(int64_t M, int64_t K, const float* A, int64_t ar, int64_t ak, const float* B, int64_t ldb,
                    float* C, int64_t ldc, bool accumulate) {
  int64_t i = 0;
  for (; i + 4 <= M; i += 4) micro<4, CV>(K, A + i * ar, ar, ak, B, ldb, C + i * ldc, ldc, accumulate);
  for (; i < M; i++) micro<1, CV>(K, A + i * ar, ar, ak, B, ldb, C + i * ldc, ldc, accumulate);
}

// C[M x N] (+)= A[M x K] @ B[K x N] (B and C rows contiguous, A strided).
void gemm(int64_t M, int64_t N, int64_t K, const float* A, int64_t ar, int64_t ak, const float* B, int64_t ldb,
          float* C, int64_t ldc, bool accumulate) {
  int64_t j = 0;
  for (; j + 4 * VW <= N; j += 4 * VW) rows_of<4>(M, K, A, ar, ak, B + j, ldb, C + j, ldc, accumulate);
  for (; j + VW <= N; j += VW) rows_of<1>(M, K, A, ar, ak, B + j, ldb, C + j, ldc, accumulate);
  for (; j < N; j++)
    for (int64_t i = 0; i < M; i++) {
      float s = accumulate ? C[i * ldc + j] : 0.0f;
      for (int64_t k = 0; k < K; k++) s += A[i * ar + k * ak] * B[k * ldb + j];
      C[i * ldc + j] = s;
    }
}

}  // namespace

extern "C" {

void per_state_forward(const float* x, const float* kernels, const float* bias, const int64_t* groups,
                       const int32_t* ends, int64_t runs, int64_t n_in, int64_t n_out, float* z) {
  int64_t start = 0;
  for (int64_t i = 0; i < runs; i++) {
    const int64_t g = groups[i], end = ends[i];
    for (int64_t r = start; r < end; r++) memcpy(z + r * n_out, bias + g * n_out, n_out * sizeof(float));
    gemm(end - start, n_out, n_in, x + start * n_in, n_in, 1, kernels + g * n_in * n_out, n_out, z + start * n_out,
         n_out, true);
    start = end;
  }
  for (int64_t e = 0; e < start * n_out; e++) z[e] = z[e] > 0.0f ? z[e] : 0.0f;
}

// Given dL/dz and z: dL/dx (if grad_x), and dL/dkernels, dL/dbias accumulated into zeroed [T, in, out], [T, out]
// (a kernel may serve several runs of a member). grad_pre [R, out] is scratch (dL/d(x W + b)).
void per_state_backward(const float* grad_z, const float* z, const float* x, const float* kernels,
                        const int64_t* groups, const int32_t* ends, int64_t runs, int64_t n_in, int64_t n_out,
                        float* grad_pre, float* grad_x, float* grad_kernels, float* grad_bias) {
  int64_t rows = runs ? ends[runs - 1] : 0;
  for (int64_t e = 0; e < rows * n_out; e++) grad_pre[e] = z[e] > 0.0f ? grad_z[e] : 0.0f;
  std::vector<float> transposed(grad_x ? n_in * n_out : 0);
  int64_t start = 0;
  for (int64_t i = 0; i < runs; i++) {
    const int64_t g = groups[i], end = ends[i], m = end - start;
    const float* w = kernels + g * n_in * n_out;
    const float* gp = grad_pre + start * n_out;
    if (grad_x) {  // dx = gp @ W^T: W^T [out, in] once per run, then the same row loop as the forward
      for (int64_t j = 0; j < n_out; j++)
        for (int64_t k = 0; k < n_in; k++) transposed[j * n_in + k] = w[k * n_out + j];
      gemm(m, n_in, n_out, gp, n_out, 1, transposed.data(), n_in, grad_x + start * n_in, n_in, false);
    }
    // dW[g] += x^T @ gp: A(k, r) = x[r, k]
    gemm(n_in, n_out, m, x + start * n_in, 1, n_in, gp, n_out, grad_kernels + g * n_in * n_out, n_out, true);
    float* gb = grad_bias + g * n_out;
    for (int64_t r = 0; r < m; r++)
      for (int64_t j = 0; j < n_out; j++) gb[j] += gp[r * n_out + j];
    start = end;
  }
}

}  // extern "C"
