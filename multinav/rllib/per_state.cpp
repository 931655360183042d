// C++ kernels of the deep level's Q-nets (multinav/rllib/per_state.py says why and what was measured):
// * per_state_forward / per_state_backward: the per-automaton-state layer, z = relu(x @ W[g] + b[g]) for every run
//   of rows that selects kernel g, in one call for all (member, automaton state) runs. The kernels are read in place
//   (torch's grouped matmul on CPU is a loop of ATen matmuls over kernels gathered into a new tensor first).
// * dueling_q_forward / dueling_q_backward: the paper net's whole pass in one call (keeping its activations when
//   asked) and the backward of that pass. Both go through the same per-run helpers (affine, affine_backward).
//
// Layout (row-major float32, contiguous): x [R, in], kernels [T, in, out], bias [T, out], z [R, out]; run i covers
// rows [ends[i-1], ends[i]) (ends[-1] = 0) and uses kernel groups[i]. Each run, and each member, is computed on its
// own in a fixed order: a member's rows give the same floats alone or batched with other members.
#include <stdint.h>
#include <string.h>
#include <vector>

namespace {

// The micro-kernel's tile, RMAX rows x CVMAX vectors of VW floats, is held in registers: RMAX * CVMAX accumulators,
// CVMAX loads and a broadcast must fit the register file, or the tile spills to memory on every k. One AVX-512
// tile on an AVX2 machine is 32 accumulators for 16 registers: measured 15x slower there (10 members x 64 rows,
// forward 3.64 ms, backward 6.96 ms, against 0.25 and 0.47 with the AVX2 tile; AMD EPYC, znver3).
#if defined(__AVX512F__)
constexpr int VW = 16, CVMAX = 4, RMAX = 4;  // 32 zmm registers (measured on an AVX-512 Xeon in earlier sessions)
#elif defined(__AVX__)
// 16 ymm registers. Measured here (fwd / bwd ms, 10 members x 64 rows): 2 x 6 0.25 / 0.47, 4 x 2 0.26 / 0.55,
// 8 x 1 0.23 / 0.68, 2 x 4 0.32 / 0.69, 1 x 8 0.30 / 0.55 (CVMAX x RMAX).
constexpr int VW = 8, CVMAX = 2, RMAX = 6;
#else
constexpr int VW = 4, CVMAX = 2, RMAX = 6;  // 128-bit vectors (SSE: 16 registers; NEON: 32)
#endif
typedef float vf __attribute__((vector_size(VW * sizeof(float))));
// Reductions (dot products, squared norms) accumulate in RW lanes whatever the machine's vector width, and sum the
// lanes in one fixed order: with no FMA contraction (-ffp-contract=off), every float is then the same on every
// instruction set. (The matrix products need no such care: each output sums over k in order, in one lane.)
constexpr int RW = 16;
typedef float rf __attribute__((vector_size(RW * sizeof(float))));
inline rf load_r(const float* p) { rf v; memcpy(&v, p, sizeof v); return v; }
inline float lanes_sum(rf acc) {
  float s = 0.0f;
  for (int i = 0; i < RW; i++) s += acc[i];
  return s;
}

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
      vf a = A[r * ar + k * ak] - vf{};  // a broadcast (x - 0 is x, folded; x + 0 is not: -0)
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
  for (; i + RMAX <= M; i += RMAX) micro<RMAX, CV>(K, A + i * ar, ar, ak, B, ldb, C + i * ldc, ldc, accumulate);
  for (; i < M; i++) micro<1, CV>(K, A + i * ar, ar, ak, B, ldb, C + i * ldc, ldc, accumulate);
}

// C[M x N] (+)= A[M x K] @ B[K x N] (B and C rows contiguous, A strided).
void gemm(int64_t M, int64_t N, int64_t K, const float* A, int64_t ar, int64_t ak, const float* B, int64_t ldb,
          float* C, int64_t ldc, bool accumulate) {
  int64_t j = 0;
  for (; j + CVMAX * VW <= N; j += CVMAX * VW) rows_of<CVMAX>(M, K, A, ar, ak, B + j, ldb, C + j, ldc, accumulate);
  for (; j + VW <= N; j += VW) rows_of<1>(M, K, A, ar, ak, B + j, ldb, C + j, ldc, accumulate);
  for (; j < N; j++)
    for (int64_t i = 0; i < M; i++) {
      float s = accumulate ? C[i * ldc + j] : 0.0f;
      for (int64_t k = 0; k < K; k++) s += A[i * ar + k * ak] * B[k * ldb + j];
      C[i * ldc + j] = s;
    }
}

// a . b over n floats, vectorised (in a fixed order: the same floats every call, on every instruction set).
inline float dot(const float* a, const float* b, int64_t n) {
  rf acc = rf{};
  int64_t u = 0;
  for (; u + RW <= n; u += RW) acc += load_r(a + u) * load_r(b + u);
  float s = lanes_sum(acc);
  for (; u < n; u++) s += a[u] * b[u];
  return s;
}

// out [cols x rows] = the transpose of a [rows x cols].
inline void transpose(const float* a, int64_t rows, int64_t cols, float* out) {
  for (int64_t j = 0; j < cols; j++)
    for (int64_t i = 0; i < rows; i++) out[j * rows + i] = a[i * cols + j];
}

inline void relu(float* z, int64_t n) {
  for (int64_t e = 0; e < n; e++) z[e] = z[e] > 0.0f ? z[e] : 0.0f;
}

// z [m, out] = x [m, in] @ w [in, out] + b [out]: one run of rows through one kernel (the caller applies the ReLU
// over all its rows at once).
inline void affine(int64_t m, int64_t n_in, int64_t n_out, const float* x, const float* w, const float* b, float* z) {
  for (int64_t r = 0; r < m; r++) memcpy(z + r * n_out, b, n_out * sizeof(float));
  gemm(m, n_out, n_in, x, n_in, 1, w, n_out, z, n_out, true);
}

// The backward of `affine` given gp = dL/dz [m, out]: dW += x^T @ gp, db += gp's column sums and, if grad_x,
// grad_x (+)= gp @ W^T (t: scratch of in * out floats for W^T, so that the row loop is the forward's).
inline void affine_backward(int64_t m, int64_t n_in, int64_t n_out, const float* x, const float* w, const float* gp,
                            float* grad_w, float* grad_b, float* grad_x, float* t, bool accumulate_x = false) {
  gemm(n_in, n_out, m, x, 1, n_in, gp, n_out, grad_w, n_out, true);  // A(k, r) = x[r, k]
  for (int64_t r = 0; r < m; r++)
    for (int64_t j = 0; j < n_out; j++) grad_b[j] += gp[r * n_out + j];
  if (grad_x) {
    transpose(w, n_in, n_out, t);
    gemm(m, n_in, n_out, gp, n_out, 1, t, n_in, grad_x, n_in, accumulate_x);
  }
}

// Calls f(start, end) for each run of equal automaton states in states[0, rows), in row order.
template <class F>
inline void state_runs(const int64_t* states, int64_t rows, F f) {
  for (int64_t start = 0, end; start < rows; start = end) {
    for (end = start + 1; end < rows && states[end] == states[start]; end++) {
    }
    f(start, end);
  }
}

}  // namespace

extern "C" {

void per_state_forward(const float* x, const float* kernels, const float* bias, const int64_t* groups,
                       const int32_t* ends, int64_t runs, int64_t n_in, int64_t n_out, float* z) {
  int64_t start = 0;
  for (int64_t i = 0; i < runs; i++) {
    const int64_t g = groups[i], end = ends[i];
    affine(end - start, n_in, n_out, x + start * n_in, kernels + g * n_in * n_out, bias + g * n_out,
           z + start * n_out);
    start = end;
  }
  relu(z, start * n_out);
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
    const int64_t g = groups[i], end = ends[i];
    affine_backward(end - start, n_in, n_out, x + start * n_in, kernels + g * n_in * n_out, grad_pre + start * n_out,
                    grad_kernels + g * n_in * n_out, grad_bias + g * n_out, grad_x ? grad_x + start * n_in : nullptr,
                    transposed.data());
    start = end;
  }
}

// Q-values of the paper's stacked Dueling nets (StackedDuelingQNet), one member after the other: hidden layers
// relu(h @ W + b), the block of each row's automaton state (over the runs of equal states of the member's rows, in
// their order), linear heads [V, A...] and Q = V + A - mean A. Parameters as the module stores them, contiguous with
// the member axis first: hidden_w[l] [m, in_l, out_l], hidden_b[l] [m, 1, out_l], block_w [m, D, in, units],
// block_b [m, D, units], head_w [m, units, 1 + A], head_b [m, 1, 1 + A]. x [m / share, rows, d], automaton
// [m / share, rows] (int64): member i reads batch i / share (share = m: rows shared by all; the members of a seed
// share its minibatch), so no copy per member is made. q [m, rows, A] out. Each member's rows pass through its
// whole net while its weights are in cache, and a pass costs about its FLOPs instead of a dozen torch ops over all
// members. With `saved` (m * rows * (sum of the hidden widths + units) floats) the activations after each ReLU are
// kept there, member after member, for dueling_q_backward.
void dueling_q_forward(int64_t members, int64_t share, int64_t rows, const float* x, int64_t d_in,
                       int64_t n_hidden, const int64_t* widths, const float* const* hidden_w,
                       const float* const* hidden_b, const float* block_w, const float* block_b,
                       int64_t n_automaton, int64_t units, const int64_t* automaton, const float* head_w,
                       const float* head_b, int64_t n_actions, float* q, float* saved) {
  int64_t widest = d_in > units ? d_in : units, total = units;
  for (int64_t l = 0; l < n_hidden; l++) {
    widest = widths[l] > widest ? widths[l] : widest;
    total += widths[l];
  }
  std::vector<float> a(saved ? 0 : rows * widest), b(saved ? 0 : rows * widest), head_t((1 + n_actions) * units),
      out(1 + n_actions);
  for (int64_t mem = 0; mem < members; mem++) {
    const float* h = x + (mem / share) * rows * d_in;
    int64_t width = d_in;
    float* next = saved ? saved + mem * rows * total : a.data();
    for (int64_t l = 0; l < n_hidden; l++) {
      const int64_t w_out = widths[l];
      affine(rows, width, w_out, h, hidden_w[l] + mem * width * w_out, hidden_b[l] + mem * w_out, next);
      relu(next, rows * w_out);
      h = next;
      width = w_out;
      next = saved ? next + rows * w_out : (next == a.data() ? b.data() : a.data());
    }
    float* z = next;  // the rows' blocks: runs of one automaton state, in row order
    const int64_t* states = automaton + (mem / share) * rows;
    state_runs(states, rows, [&](int64_t start, int64_t end) {
      const int64_t g = mem * n_automaton + states[start];
      affine(end - start, width, units, h + start * width, block_w + g * width * units, block_b + g * units,
             z + start * units);
    });
    relu(z, rows * units);
    const int64_t n_head = 1 + n_actions;  // heads: a dot product per output, over the transposed head kernel
    transpose(head_w + mem * units * n_head, units, n_head, head_t.data());
    for (int64_t r = 0; r < rows; r++) {
      for (int64_t c = 0; c < n_head; c++)
        out[c] = head_b[mem * n_head + c] + dot(z + r * units, head_t.data() + c * units, units);
      float mean = 0.0f;
      for (int64_t c = 1; c < n_head; c++) mean += out[c];
      mean /= (float)n_actions;
      float* qr = q + (mem * rows + r) * n_actions;
      for (int64_t c = 1; c < n_head; c++) qr[c - 1] = out[0] + out[c] - mean;
    }
  }
}

// Gradients of sum(grad_q * q) for dueling_q_forward's pass (its `saved` activations): every parameter's gradient
// in tensors shaped as the parameters, zeroed by the caller (the block kernels accumulate over a member's runs).
// No gradient for x (the observations); x, automaton and share as in dueling_q_forward.
void dueling_q_backward(int64_t members, int64_t share, int64_t rows, const float* x, int64_t d_in,
                        int64_t n_hidden, const int64_t* widths, const float* const* hidden_w, const float* block_w,
                        int64_t n_automaton, int64_t units, const int64_t* automaton, const float* head_w,
                        int64_t n_actions, const float* saved, const float* grad_q, float* const* grad_hidden_w,
                        float* const* grad_hidden_b, float* grad_block_w, float* grad_block_b, float* grad_head_w,
                        float* grad_head_b) {
  int64_t widest = d_in > units ? d_in : units, total = units;
  for (int64_t l = 0; l < n_hidden; l++) {
    widest = widths[l] > widest ? widths[l] : widest;
    total += widths[l];
  }
  const int64_t n_head = 1 + n_actions;
  std::vector<float> dout(rows * n_head), dz(rows * units), dh(rows * widest), dh_prev(rows * widest),
      t(widest * widest > n_head * units ? widest * widest : n_head * units), head_grad_t(n_head * units);
  for (int64_t mem = 0; mem < members; mem++) {
    const float* acts = saved + mem * rows * total;  // hidden activations, then z
    const float* z = acts + (total - units) * rows;
    const float* gq = grad_q + mem * rows * n_actions;
    for (int64_t r = 0; r < rows; r++) {  // Q = V + A - mean A
      float sum = 0.0f;
      for (int64_t a = 0; a < n_actions; a++) sum += gq[r * n_actions + a];
      dout[r * n_head] = sum;
      for (int64_t a = 0; a < n_actions; a++) dout[r * n_head + 1 + a] = gq[r * n_actions + a] - sum / (float)n_actions;
    }
    // heads: dW^T = dout^T @ z (vectorised over units), db = column sums, dz = dout @ W^T
    gemm(n_head, units, rows, dout.data(), 1, n_head, z, units, head_grad_t.data(), units, false);
    transpose(head_grad_t.data(), n_head, units, grad_head_w + mem * units * n_head);
    for (int64_t r = 0; r < rows; r++)
      for (int64_t c = 0; c < n_head; c++) grad_head_b[mem * n_head + c] += dout[r * n_head + c];
    transpose(head_w + mem * units * n_head, units, n_head, t.data());
    gemm(rows, units, n_head, dout.data(), n_head, 1, t.data(), units, dz.data(), units, false);
    for (int64_t e = 0; e < rows * units; e++) dz[e] = z[e] > 0.0f ? dz[e] : 0.0f;
    // blocks, run by run
    const int64_t width = n_hidden ? widths[n_hidden - 1] : d_in;
    const float* member_x = x + (mem / share) * rows * d_in;
    const float* h = n_hidden ? z - rows * width : member_x;
    const int64_t* states = automaton + (mem / share) * rows;
    state_runs(states, rows, [&](int64_t start, int64_t end) {
      const int64_t g = mem * n_automaton + states[start];
      affine_backward(end - start, width, units, h + start * width, block_w + g * width * units,
                      dz.data() + start * units, grad_block_w + g * width * units, grad_block_b + g * units,
                      n_hidden ? dh.data() + start * width : nullptr, t.data());
    });
    // hidden layers, last to first
    for (int64_t l = n_hidden - 1; l >= 0; l--) {
      const int64_t w_out = widths[l], w_in = l ? widths[l - 1] : d_in;
      const float* out_l = h;  // this layer's activations
      const float* in_l = l ? out_l - rows * w_in : member_x;
      for (int64_t e = 0; e < rows * w_out; e++) dh[e] = out_l[e] > 0.0f ? dh[e] : 0.0f;
      affine_backward(rows, w_in, w_out, in_l, hidden_w[l] + mem * w_in * w_out, dh.data(),
                      grad_hidden_w[l] + mem * w_in * w_out, grad_hidden_b[l] + mem * w_out,
                      l ? dh_prev.data() : nullptr, t.data());
      if (l) dh.swap(dh_prev);
      h = in_l;
    }
  }
}

}  // extern "C"

namespace {

// The paper's net for the whole SGD step and members_q: its parameters' floats per member (in the step's order:
// hidden_w..., hidden_b..., block_w, block_b, head_w, head_b), the activations a pass with gradient keeps per row,
// and the pass and its backward on one member's parameters (dueling_q_forward / dueling_q_backward, one member).
struct PaperNet {
  int64_t d_in, n_hidden;
  const int64_t* widths;
  int64_t n_automaton, units, n_actions, saved_per_row;
  std::vector<int64_t> size;

  explicit PaperNet(const int64_t* dims)
      : d_in(dims[0]), n_hidden(dims[1]), widths(dims + 2), n_automaton(dims[2 + dims[1]]),
        units(dims[3 + dims[1]]), n_actions(dims[4 + dims[1]]), saved_per_row(units), size(2 * n_hidden + 4) {
    int64_t in = d_in;
    for (int64_t l = 0; l < n_hidden; l++) {
      size[l] = in * widths[l];
      size[n_hidden + l] = widths[l];
      saved_per_row += widths[l];
      in = widths[l];
    }
    size[2 * n_hidden] = n_automaton * in * units;
    size[2 * n_hidden + 1] = n_automaton * units;
    size[2 * n_hidden + 2] = units * (1 + n_actions);
    size[2 * n_hidden + 3] = 1 + n_actions;
  }
  void forward(const float* const* p, int64_t rows, const float* x, const int64_t* a, float* q, float* keep) {
    const int64_t n = n_hidden;
    dueling_q_forward(1, 1, rows, x, d_in, n, widths, p, p + n, p[2 * n], p[2 * n + 1], n_automaton, units, a,
                      p[2 * n + 2], p[2 * n + 3], n_actions, q, keep);
  }
  void backward(const float* const* p, int64_t rows, const float* x, const int64_t* a, const float* saved,
                const float* grad_q, float* const* g) {
    const int64_t n = n_hidden;
    dueling_q_backward(1, 1, rows, x, d_in, n, widths, p, p[2 * n], n_automaton, units, a, p[2 * n + 2], n_actions,
                       saved, grad_q, g, g + n, g[2 * n], g[2 * n + 1], g[2 * n + 2], g[2 * n + 3]);
  }
};

// The reference's RLlib 1.13 graph (module.py StackedReferenceQNet), per member: hidden layers
// h = relu(h @ W + b) * scale + shift; the row's block z1 = relu(h @ block_w[q] + block_b[q]) * block_scale[q] +
// block_shift[q]; its block output layer z2 = relu(z1 @ out_w[q] + out_b[q]) (H units); dueling heads V =
// relu(z2 @ Wv + bv) @ wv + bv', A = relu(z2 @ Wa + ba) @ wa + ba'; Q = V + A - mean A. Parameters in the step's
// order: W..., b..., scale..., shift... (per hidden layer), then block_w, block_b, block_scale, block_shift, out_w,
// out_b, value_hidden_w, value_hidden_b, adv_hidden_w, adv_hidden_b, value_w, value_b, adv_w, adv_b. Kept per row
// by a pass with gradient: each hidden layer's ReLU output and h, then z1 before and after its affine map, z2, and
// the heads' hidden layers. Scratch is held here, sized on first use (a pass without `keep` works in it).
struct ReferenceNet {
  int64_t d_in, n_hidden;
  const int64_t* widths;
  int64_t n_automaton, units, head, n_actions, saved_per_row, widest;
  std::vector<int64_t> size;
  std::vector<float> work, head_t, dv, dadv, dvh, dah, dz2, dz1, dh, dh_prev, t;

  explicit ReferenceNet(const int64_t* dims)
      : d_in(dims[0]), n_hidden(dims[1]), widths(dims + 2), n_automaton(dims[2 + dims[1]]),
        units(dims[3 + dims[1]]), head(dims[4 + dims[1]]), n_actions(dims[5 + dims[1]]),
        saved_per_row(2 * units + 3 * head), widest(d_in > units ? d_in : units), size(4 * n_hidden + 14) {
    const int64_t n = n_hidden, d = n_automaton;
    int64_t in = d_in;
    for (int64_t l = 0; l < n; l++) {
      size[l] = in * widths[l];
      size[n + l] = size[2 * n + l] = size[3 * n + l] = widths[l];
      saved_per_row += 2 * widths[l];
      widest = widths[l] > widest ? widths[l] : widest;
      in = widths[l];
    }
    const int64_t sizes[14] = {d * in * units, d * units, d, d, d * units * head, d * head, head * head, head,
                               head * head, head, head, 1, head * n_actions, n_actions};
    for (int64_t k = 0; k < 14; k++) size[4 * n + k] = sizes[k];
  }

  void forward(const float* const* p, int64_t rows, const float* x, const int64_t* a, float* q, float* keep) {
    const int64_t n = n_hidden, U = units, H = head, A = n_actions;
    if (!keep) {
      if ((int64_t)work.size() < rows * saved_per_row) work.resize(rows * saved_per_row);
      keep = work.data();
    }
    const float* h = x;
    int64_t width = d_in;
    float* next = keep;
    for (int64_t l = 0; l < n; l++) {
      const int64_t w = widths[l];
      float* act = next;
      float* hl = act + rows * w;
      affine(rows, width, w, h, p[l], p[n + l], act);
      relu(act, rows * w);
      const float *scale = p[2 * n + l], *shift = p[3 * n + l];
      for (int64_t r = 0; r < rows; r++)
        for (int64_t j = 0; j < w; j++) hl[r * w + j] = act[r * w + j] * scale[j] + shift[j];
      h = hl;
      width = w;
      next = hl + rows * w;
    }
    const float* const* top = p + 4 * n;
    float *z1a = next, *z1 = z1a + rows * U, *z2 = z1 + rows * U, *vh = z2 + rows * H, *ah = vh + rows * H;
    state_runs(a, rows, [&](int64_t start, int64_t end) {
      const int64_t g = a[start];
      affine(end - start, width, U, h + start * width, top[0] + g * width * U, top[1] + g * U, z1a + start * U);
    });
    relu(z1a, rows * U);
    for (int64_t r = 0; r < rows; r++) {
      const float scale = top[2][a[r]], shift = top[3][a[r]];
      for (int64_t j = 0; j < U; j++) z1[r * U + j] = z1a[r * U + j] * scale + shift;
    }
    state_runs(a, rows, [&](int64_t start, int64_t end) {
      const int64_t g = a[start];
      affine(end - start, U, H, z1 + start * U, top[4] + g * U * H, top[5] + g * H, z2 + start * H);
    });
    relu(z2, rows * H);
    affine(rows, H, H, z2, top[6], top[7], vh);
    relu(vh, rows * H);
    affine(rows, H, H, z2, top[8], top[9], ah);
    relu(ah, rows * H);
    head_t.resize(A * H);  // the advantage kernel transposed: a dot product per output
    transpose(top[12], H, A, head_t.data());
    std::vector<float> adv(A);
    for (int64_t r = 0; r < rows; r++) {
      const float value = top[11][0] + dot(vh + r * H, top[10], H);
      float mean = 0.0f;
      for (int64_t c = 0; c < A; c++) {
        adv[c] = top[13][c] + dot(ah + r * H, head_t.data() + c * H, H);
        mean += adv[c];
      }
      mean /= (float)A;
      for (int64_t c = 0; c < A; c++) q[r * A + c] = value + adv[c] - mean;
    }
  }

  // Gradients of sum(grad_q * q) for the pass that kept `saved`, accumulated into g (zeroed by the caller).
  void backward(const float* const* p, int64_t rows, const float* x, const int64_t* a, const float* saved,
                const float* grad_q, float* const* g) {
    const int64_t n = n_hidden, U = units, H = head, A = n_actions;
    const float* const* top = p + 4 * n;
    float* const* gtop = g + 4 * n;
    dv.resize(rows);
    dadv.resize(rows * A);
    dvh.resize(rows * H);
    dah.resize(rows * H);
    dz2.resize(rows * H);
    dz1.resize(rows * U);
    dh.resize(rows * widest);
    dh_prev.resize(rows * widest);
    const int64_t wt = widest * widest > H * H ? widest * widest : H * H;
    t.resize(wt > U * H ? wt : U * H);
    head_t.resize(A * H);
    int64_t hidden_floats = 0;
    for (int64_t l = 0; l < n; l++) hidden_floats += 2 * widths[l];
    const float *z1a = saved + rows * hidden_floats, *z1 = z1a + rows * U, *z2 = z1 + rows * U, *vh = z2 + rows * H,
                *ah = vh + rows * H;
    for (int64_t r = 0; r < rows; r++) {  // Q = V + A - mean A
      float sum = 0.0f;
      for (int64_t c = 0; c < A; c++) sum += grad_q[r * A + c];
      dv[r] = sum;
      for (int64_t c = 0; c < A; c++) dadv[r * A + c] = grad_q[r * A + c] - sum / (float)A;
    }
    // value head: dwv += vh^T dv, dbv' += sum dv, dvh = dv wv^T (through the ReLU)
    for (int64_t r = 0; r < rows; r++) {
      for (int64_t j = 0; j < H; j++) gtop[10][j] += vh[r * H + j] * dv[r];
      gtop[11][0] += dv[r];
      for (int64_t j = 0; j < H; j++) dvh[r * H + j] = vh[r * H + j] > 0.0f ? dv[r] * top[10][j] : 0.0f;
    }
    // advantage head: dwa^T = dadv^T @ ah (vectorised over H), dba' = column sums, dah = dadv @ wa^T
    gemm(A, H, rows, dadv.data(), 1, A, ah, H, head_t.data(), H, false);
    for (int64_t j = 0; j < H; j++)
      for (int64_t c = 0; c < A; c++) gtop[12][j * A + c] += head_t[c * H + j];
    for (int64_t r = 0; r < rows; r++)
      for (int64_t c = 0; c < A; c++) gtop[13][c] += dadv[r * A + c];
    transpose(top[12], H, A, head_t.data());
    gemm(rows, H, A, dadv.data(), A, 1, head_t.data(), H, dah.data(), H, false);
    for (int64_t e = 0; e < rows * H; e++) dah[e] = ah[e] > 0.0f ? dah[e] : 0.0f;
    // the heads' hidden layers, both from z2: dz2 = dvh @ Wv^T + dah @ Wa^T (through z2's ReLU)
    affine_backward(rows, H, H, z2, top[6], dvh.data(), gtop[6], gtop[7], dz2.data(), t.data());
    affine_backward(rows, H, H, z2, top[8], dah.data(), gtop[8], gtop[9], dz2.data(), t.data(), true);
    for (int64_t e = 0; e < rows * H; e++) dz2[e] = z2[e] > 0.0f ? dz2[e] : 0.0f;
    // block output layers and blocks, run by run
    const int64_t width = n ? widths[n - 1] : d_in;
    const float* h = n ? saved + rows * (hidden_floats - width) : x;  // the last hidden layer's h
    state_runs(a, rows, [&](int64_t start, int64_t end) {
      const int64_t s = a[start];
      affine_backward(end - start, U, H, z1 + start * U, top[4] + s * U * H, dz2.data() + start * H,
                      gtop[4] + s * U * H, gtop[5] + s * H, dz1.data() + start * U, t.data());
    });
    for (int64_t r = 0; r < rows; r++) {  // z1 = z1a * scale[q] + shift[q], z1a = relu(...)
      const int64_t s = a[r];
      const float scale = top[2][s];
      float d_scale = 0.0f, d_shift = 0.0f;
      for (int64_t j = 0; j < U; j++) {
        const float gz = dz1[r * U + j];
        d_scale += gz * z1a[r * U + j];
        d_shift += gz;
        dz1[r * U + j] = z1a[r * U + j] > 0.0f ? gz * scale : 0.0f;
      }
      gtop[2][s] += d_scale;
      gtop[3][s] += d_shift;
    }
    state_runs(a, rows, [&](int64_t start, int64_t end) {
      const int64_t s = a[start];
      affine_backward(end - start, width, U, h + start * width, top[0] + s * width * U, dz1.data() + start * U,
                      gtop[0] + s * width * U, gtop[1] + s * U, n ? dh.data() + start * width : nullptr, t.data());
    });
    // hidden layers, last to first: h_l = act_l * scale_l + shift_l, act_l = relu(h_{l-1} @ W_l + b_l)
    const float* out_l = saved + rows * hidden_floats;
    for (int64_t l = n - 1; l >= 0; l--) {
      const int64_t w = widths[l], w_in = l ? widths[l - 1] : d_in;
      out_l -= 2 * rows * w;  // this layer's activations, then its h
      const float* act = out_l;
      const float* in_l = l ? out_l - rows * w_in : x;  // the previous layer's h
      const float* scale = p[2 * n + l];
      for (int64_t r = 0; r < rows; r++)
        for (int64_t j = 0; j < w; j++) {
          const float gh = dh[r * w + j];
          g[2 * n + l][j] += gh * act[r * w + j];
          g[3 * n + l][j] += gh;
          dh[r * w + j] = act[r * w + j] > 0.0f ? gh * scale[j] : 0.0f;
        }
      affine_backward(rows, w_in, w, in_l, p[l], dh.data(), g[l], g[n + l], l ? dh_prev.data() : nullptr, t.data());
      if (l) dh.swap(dh_prev);
    }
  }
};

// n_steps consecutive SGD steps of a stacked Dueling DQN (double Q, importance-weighted Huber loss, global-norm
// clipping per member, Adam per member) for the members in `member_index` (n_groups groups of `group` members: a
// seed's members share its minibatches; step k's minibatch of group b is rows [k * rows, (k + 1) * rows) of batch b
// of x, automaton, next_x, next_automaton, actions, terminated, weights [n_groups, n_steps * rows, ...]). Each step,
// member after member: its three passes (s with activations kept, s' online, s' target), the loss and dL/dQ, the
// backward into a scratch gradient, the norm; then, if every member of the group has a finite norm, the clipped Adam
// step of each (else the group's step is skipped, stepped[b] = 0). A member's weights, its Adam state and its
// gradient stay in cache from its first pass to its step, instead of each pass and the optimiser streaming over all
// members. `params` / `target`: the net's parameters in its order (PaperNet, ReferenceNet), member axis first;
// exp_avg, exp_avg_sq the same shapes, steps[p] [members] (MemberAdam's state). rewards [n_groups * group, rows]:
// each member's own column (shaped or true). Adam as torch's fused CPU kernel: m += (1 - beta1)(g - m), v = beta2 v +
// (1 - beta2) g^2, p -= (lr / (1 - beta1^t)) m / (sqrt(v) / sqrt(1 - beta2^t) + eps). Out: td_abs [n_groups *
// group, n_steps * rows] (|Q(s, a) - target|), loss and norm [n_steps, n_groups * group], stepped [n_steps, n_groups].
template <class Net>
void sgd_steps(Net& model, int64_t n_steps, int64_t n_groups, int64_t group, const int64_t* member_index,
               int64_t rows, const float* x, const int64_t* automaton, const float* next_x,
               const int64_t* next_automaton, const int64_t* actions, const float* rewards, const float* terminated,
               const float* weights, float* const* params, const float* const* target, float* const* exp_avg,
               float* const* exp_avg_sq, float* const* steps, float gamma, float delta, float max_norm, float lr,
               float beta1, float beta2, float eps, float* td_abs, float* loss, float* norm, uint8_t* stepped) {
  const int64_t n_params = (int64_t)model.size.size(), n_actions = model.n_actions, d_in = model.d_in;
  const std::vector<int64_t>& size = model.size;  // floats per member of each parameter
  int64_t per_member = 0;
  for (int64_t p = 0; p < n_params; p++) per_member += size[p];
  std::vector<float> grad(group * per_member), saved(rows * model.saved_per_row), q(rows * n_actions),
      q_next(rows * n_actions), q_target(rows * n_actions), grad_q(rows * n_actions);
  std::vector<const float*> net(n_params);
  std::vector<float*> g_ptr(n_params);
  auto member_net = [&](const float* const* stack, int64_t m) {
    for (int64_t p = 0; p < n_params; p++) net[p] = stack[p] + m * size[p];
  };
  auto pass = [&](const float* const* stack, int64_t m, const float* xb, const int64_t* ab, float* out, float* keep) {
    member_net(stack, m);
    model.forward(net.data(), rows, xb, ab, out, keep);
  };
  const int64_t stride = n_steps * rows;  // rows of a group's batch
  const int64_t n_members = n_groups * group;
  for (int64_t step = 0; step < n_steps; step++)
  for (int64_t b = 0; b < n_groups; b++) {
    const int64_t first = b * stride + step * rows;  // this step's minibatch of group b
    const float *xb = x + first * d_in, *nxb = next_x + first * d_in;
    const int64_t *ab = automaton + first, *nab = next_automaton + first, *act = actions + first;
    const float *term = terminated + first, *w = weights + first;
    memset(grad.data(), 0, grad.size() * sizeof(float));
    bool finite = true;
    for (int64_t j = 0; j < group; j++) {
      const int64_t i = b * group + j, m = member_index[i];
      pass(params, m, xb, ab, q.data(), saved.data());
      pass(params, m, nxb, nab, q_next.data(), nullptr);
      pass(target, m, nxb, nab, q_target.data(), nullptr);
      const float* r = rewards + i * stride + step * rows;
      float* td = td_abs + i * stride + step * rows;
      float sum = 0.0f;
      memset(grad_q.data(), 0, grad_q.size() * sizeof(float));
      for (int64_t k = 0; k < rows; k++) {  // double Q: the online net picks a*, the target net values it
        const float* qn = q_next.data() + k * n_actions;
        int64_t best = 0;
        for (int64_t a = 1; a < n_actions; a++)
          if (qn[a] > qn[best]) best = a;  // the first of equal maxima, as argmax
        const float y = r[k] + gamma * (1.0f - term[k]) * q_target[k * n_actions + best];
        const float diff = q[k * n_actions + act[k]] - y, size_diff = diff < 0 ? -diff : diff;
        td[k] = size_diff;
        sum += w[k] * (size_diff < delta ? 0.5f * diff * diff : delta * (size_diff - 0.5f * delta));
        grad_q[k * n_actions + act[k]] = w[k] * (diff > delta ? delta : diff < -delta ? -delta : diff) / (float)rows;
      }
      loss[step * n_members + i] = sum / (float)rows;
      float* gm = grad.data() + j * per_member;
      for (int64_t p = 0; p < n_params; p++) {
        g_ptr[p] = gm;
        gm += size[p];
      }
      member_net(params, m);
      model.backward(net.data(), rows, xb, ab, saved.data(), grad_q.data(), g_ptr.data());
      const float* g = grad.data() + j * per_member;
      rf acc = rf{};
      int64_t e = 0;
      for (; e + RW <= per_member; e += RW) {
        const rf v = load_r(g + e);
        acc += v * v;
      }
      float squares = lanes_sum(acc);
      for (; e < per_member; e++) squares += g[e] * g[e];
      norm[step * n_members + i] = __builtin_sqrtf(squares);
      finite = finite && __builtin_isfinite(norm[step * n_members + i]);
    }
    stepped[step * n_groups + b] = finite;
    if (!finite) continue;
    for (int64_t j = 0; j < group; j++) {
      const int64_t i = b * group + j, m = member_index[i];
      const float scale = max_norm / (norm[step * n_members + i] + 1e-6f);
      const float* __restrict g = grad.data() + j * per_member;
      for (int64_t p = 0; p < n_params; p++) {
        const double t = (steps[p][m] += 1.0f);
        const float step_size = (float)(lr / (1.0 - __builtin_pow(beta1, t)));
        const float bc2_sqrt = (float)__builtin_sqrt(1.0 - __builtin_pow(beta2, t));
        float* __restrict pm = params[p] + m * size[p];
        float* __restrict mm = exp_avg[p] + m * size[p];
        float* __restrict vm = exp_avg_sq[p] + m * size[p];
        const bool clip = scale < 1.0f;  // a scale of 1 leaves the gradient as it is
        for (int64_t e = 0; e < size[p]; e++) {
          const float ge = clip ? g[e] * scale : g[e];
          mm[e] = mm[e] + (1.0f - beta1) * (ge - mm[e]);
          vm[e] = vm[e] * beta2 + (1.0f - beta2) * ge * ge;
          pm[e] = pm[e] - step_size * mm[e] / (__builtin_sqrtf(vm[e]) / bc2_sqrt + eps);
        }
        g += size[p];
      }
    }
  }
}

// Q-values of the members member_index[i] (i < n) of a stacked net; member i reads batch i / share of x
// [n / share, rows, d_in] and automaton [n / share, rows]; q [n, rows, A] out and, if `greedy`, each row's greedy
// action [n, rows] (the first of equal maxima, a NaN above any number: torch's argmax). A member's Q-values are the
// floats of its passes in the whole step (and, the paper's, of dueling_q_forward).
template <class Net>
void q_of_members(Net& model, int64_t n, const int64_t* member_index, int64_t share, int64_t rows, const float* x,
                  const int64_t* automaton, const float* const* params, float* q, int64_t* greedy) {
  const int64_t n_params = (int64_t)model.size.size(), A = model.n_actions;
  std::vector<const float*> net(n_params);
  for (int64_t i = 0; i < n; i++) {
    for (int64_t p = 0; p < n_params; p++) net[p] = params[p] + member_index[i] * model.size[p];
    float* qi = q + i * rows * A;
    model.forward(net.data(), rows, x + (i / share) * rows * model.d_in, automaton + (i / share) * rows, qi, nullptr);
    if (!greedy) continue;
    for (int64_t r = 0; r < rows; r++) {
      const float* qr = qi + r * A;
      int64_t best = 0;
      for (int64_t a = 1; a < A; a++)
        if (!(qr[best] != qr[best]) && (qr[a] > qr[best] || qr[a] != qr[a])) best = a;
      greedy[i * rows + r] = best;
    }
  }
}

}  // namespace

extern "C" {

// The whole SGD steps (sgd_steps) of the paper's net: dims = d_in, n_hidden, widths..., n_automaton, units,
// n_actions.
void dqn_sgd_step(int64_t n_steps, int64_t n_groups, int64_t group, const int64_t* member_index, int64_t rows,
                  const float* x, const int64_t* automaton, const float* next_x, const int64_t* next_automaton,
                  const int64_t* actions, const float* rewards, const float* terminated, const float* weights,
                  const int64_t* dims, float* const* params, const float* const* target, float* const* exp_avg,
                  float* const* exp_avg_sq, float* const* steps, float gamma, float delta, float max_norm, float lr,
                  float beta1, float beta2, float eps, float* td_abs, float* loss, float* norm, uint8_t* stepped) {
  PaperNet model(dims);
  sgd_steps(model, n_steps, n_groups, group, member_index, rows, x, automaton, next_x, next_automaton, actions,
            rewards, terminated, weights, params, target, exp_avg, exp_avg_sq, steps, gamma, delta, max_norm, lr,
            beta1, beta2, eps, td_abs, loss, norm, stepped);
}

// The same for the reference's net: dims = d_in, n_hidden, widths..., n_automaton, units, head units, n_actions.
void reference_sgd_step(int64_t n_steps, int64_t n_groups, int64_t group, const int64_t* member_index, int64_t rows,
                        const float* x, const int64_t* automaton, const float* next_x, const int64_t* next_automaton,
                        const int64_t* actions, const float* rewards, const float* terminated, const float* weights,
                        const int64_t* dims, float* const* params, const float* const* target, float* const* exp_avg,
                        float* const* exp_avg_sq, float* const* steps, float gamma, float delta, float max_norm,
                        float lr, float beta1, float beta2, float eps, float* td_abs, float* loss, float* norm,
                        uint8_t* stepped) {
  ReferenceNet model(dims);
  sgd_steps(model, n_steps, n_groups, group, member_index, rows, x, automaton, next_x, next_automaton, actions,
            rewards, terminated, weights, params, target, exp_avg, exp_avg_sq, steps, gamma, delta, max_norm, lr,
            beta1, beta2, eps, td_abs, loss, norm, stepped);
}

// q_of_members for the paper's net (reference = 0, dims as dqn_sgd_step's) or the reference's (1, as
// reference_sgd_step's): acting and evaluation in one call, without copying the selected members' weights.
void members_q(int64_t reference, int64_t n, const int64_t* member_index, int64_t share, int64_t rows, const float* x,
               const int64_t* automaton, const int64_t* dims, const float* const* params, float* q, int64_t* greedy) {
  if (reference) {
    ReferenceNet model(dims);
    q_of_members(model, n, member_index, share, rows, x, automaton, params, q, greedy);
  } else {
    PaperNet model(dims);
    q_of_members(model, n, member_index, share, rows, x, automaton, params, q, greedy);
  }
}

}  // extern "C"
