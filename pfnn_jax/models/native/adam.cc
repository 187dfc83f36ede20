// One Adam step over one parameter array, in one pass (pfnn_jax.models.native.adam).
//
// XLA's CPU backend writes Adam's two moments and the parameters with three loop
// fusions, and the third reads the two new moments back: 7 array reads and 3 writes per
// parameter array and step. This kernel reads g, p, m, v once and writes p, m, v once
// (4 reads, 3 writes), split over XLA's intra-op thread pool. With ``l1`` nonzero it
// also adds the gradient of an L1 term on p, l1 sign(p) (+l1 at p = 0, as JAX
// differentiates |p|), to g: the pass XLA spends materialising that sum goes too. It
// also returns sum |p| of the parameters it was given (the L1 term's value, for the
// loss), from each chunk while the chunk is in cache, instead of XLA's reduction pass.
//
// The arithmetic is optax.adam's as written (optax 0.2: scale_by_adam with eps_root 0,
// then scale(-lr), then apply_updates), in float32, each operation rounded once:
//   g  = (p >= 0 ? l1 : -l1) + g         (only when l1 != 0)
//   m' = g (1 - b1) + m b1               v' = (g g) (1 - b2) + v b2
//   u  = (m' r1) / (sqrt(v' r2) + eps)   p' = p + u (-lr)
// with r1 = 1 / (1 - b1^t) and r2 = 1 / (1 - b2^t) computed by the caller, as XLA turns
// optax's divisions by the bias corrections into these products. XLA's own rounding of
// the same lines moves with the program around them (LLVM contracts some of them into
// fused multiply-adds, for some elements and not others), so the results are optax's to
// float32 rounding, not always bit for bit: tests/models/native/test_adam.py bounds the difference
// per step and checks a run against Adam in float64. Built with -ffp-contract=off
// (pfnn_jax/models/native/__init__.py), so the compiler adds no fused multiply-adds either.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <memory>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

struct Constants {
  float b1, b2, one_minus_b1, one_minus_b2, eps, neg_lr, r1, r2, l1;
};

template <bool kL1>
void AdamRange(const float* __restrict__ g, const float* __restrict__ p,
               const float* __restrict__ m, const float* __restrict__ v,
               float* __restrict__ p_out, float* __restrict__ m_out, float* __restrict__ v_out,
               int64_t n, const Constants c) {
  const float b1 = c.b1, b2 = c.b2, omb1 = c.one_minus_b1, omb2 = c.one_minus_b2;
  const float eps = c.eps, neg_lr = c.neg_lr, r1 = c.r1, r2 = c.r2, l1 = c.l1;
  for (int64_t i = 0; i < n; ++i) {
    const float gi = kL1 ? (p[i] >= 0.0f ? l1 : -l1) + g[i] : g[i];
    const float mi = gi * omb1 + m[i] * b1;
    const float vi = (gi * gi) * omb2 + v[i] * b2;
    const float u = (mi * r1) / (std::sqrt(vi * r2) + eps);
    p_out[i] = p[i] + u * neg_lr;
    m_out[i] = mi;
    v_out[i] = vi;
  }
}

// sum |p[0, n)|: 16 independent float lanes (so the compiler vectorises it without
// reassociating anything), then the lanes and the tail in order. Deterministic.
double AbsSum(const float* __restrict__ p, int64_t n) {
  constexpr int kLanes = 16;
  float lane[kLanes] = {};
  int64_t i = 0;
  for (; i + kLanes <= n; i += kLanes) {
    for (int j = 0; j < kLanes; ++j) lane[j] += std::fabs(p[i + j]);
  }
  double s = 0.0;
  for (int j = 0; j < kLanes; ++j) s += lane[j];
  for (; i < n; ++i) s += std::fabs(p[i]);
  return s;
}

// Chunks are claimed from one counter by the calling thread and by helper tasks on the
// pool; the caller waits until every chunk is done, not until every helper has started,
// so a helper that starts late finds nothing left and returns (it holds the job alive).
struct Job {
  const float *g, *p, *m, *v;
  float *p_out, *m_out, *v_out;
  Constants c;
  int64_t n, chunk, n_chunks;
  std::vector<double> abs_sums;  // one per chunk, of p before its update (p_out aliases p)
  std::atomic<int64_t> next{0}, done{0};

  void Work() {
    for (int64_t k; (k = next.fetch_add(1, std::memory_order_relaxed)) < n_chunks;) {
      const int64_t lo = k * chunk, len = std::min(n, lo + chunk) - lo;
      abs_sums[k] = AbsSum(p + lo, len);
      if (c.l1 != 0.0f) {
        AdamRange<true>(g + lo, p + lo, m + lo, v + lo, p_out + lo, m_out + lo, v_out + lo, len, c);
      } else {
        AdamRange<false>(g + lo, p + lo, m + lo, v + lo, p_out + lo, m_out + lo, v_out + lo, len, c);
      }
      done.fetch_add(1, std::memory_order_release);
    }
  }
};

constexpr int64_t kChunk = 16384;  // elements: 64 KB of each array

ffi::Error AdamImpl(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> g, ffi::Buffer<ffi::F32> p,
                    ffi::Buffer<ffi::F32> m, ffi::Buffer<ffi::F32> v,
                    ffi::Buffer<ffi::F32> scalars, ffi::ResultBuffer<ffi::F32> p_out,
                    ffi::ResultBuffer<ffi::F32> m_out, ffi::ResultBuffer<ffi::F32> v_out,
                    ffi::ResultBuffer<ffi::F32> abs_sum,
                    float b1, float b2, float one_minus_b1, float one_minus_b2, float eps,
                    float l1) {
  const int64_t n = g.element_count();
  if (p.element_count() != n || m.element_count() != n || v.element_count() != n ||
      scalars.element_count() != 3 || abs_sum->element_count() != 1) {
    return ffi::Error::InvalidArgument("pfnn_adam: g, p, m, v must have one size; scalars 3");
  }
  const float* s = scalars.typed_data();  // -lr, 1 / (1 - b1^t), 1 / (1 - b2^t)
  auto job = std::make_shared<Job>();
  job->g = g.typed_data();
  job->p = p.typed_data();
  job->m = m.typed_data();
  job->v = v.typed_data();
  job->p_out = p_out->typed_data();
  job->m_out = m_out->typed_data();
  job->v_out = v_out->typed_data();
  job->c = Constants{b1, b2, one_minus_b1, one_minus_b2, eps, s[0], s[1], s[2], l1};
  job->n = n;
  job->chunk = kChunk;
  job->n_chunks = (n + kChunk - 1) / kChunk;
  job->abs_sums.assign(job->n_chunks, 0.0);
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), job->n_chunks - 1);
  for (int64_t t = 0; t < helpers; ++t) pool.Schedule([job] { job->Work(); });
  job->Work();
  while (job->done.load(std::memory_order_acquire) < job->n_chunks) {
  }
  double total = 0.0;
  for (double s : job->abs_sums) total += s;
  abs_sum->typed_data()[0] = static_cast<float>(total);
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(PfnnAdam, AdamImpl,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::ThreadPool>()
                                  .Arg<ffi::Buffer<ffi::F32>>()  // g
                                  .Arg<ffi::Buffer<ffi::F32>>()  // p
                                  .Arg<ffi::Buffer<ffi::F32>>()  // m
                                  .Arg<ffi::Buffer<ffi::F32>>()  // v
                                  .Arg<ffi::Buffer<ffi::F32>>()  // -lr, r1, r2
                                  .Ret<ffi::Buffer<ffi::F32>>()  // p'
                                  .Ret<ffi::Buffer<ffi::F32>>()  // m'
                                  .Ret<ffi::Buffer<ffi::F32>>()  // v'
                                  .Ret<ffi::Buffer<ffi::F32>>()  // sum |p|, shape ()
                                  .Attr<float>("b1")
                                  .Attr<float>("b2")
                                  .Attr<float>("one_minus_b1")
                                  .Attr<float>("one_minus_b2")
                                  .Attr<float>("eps")
                                  .Attr<float>("l1"));
