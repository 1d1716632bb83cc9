// SPDX-License-Identifier: Apache-2.0
#include "vitrail/learning/learn.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <queue>

#include "random.h"
#include "vitrail/solvers/nnls.h"
#include "vitrail/version.h"

namespace vitrail {

namespace {

// Sparse codes of a batch: up to `cap` non-zeros per vector.
struct CodeBatch {
  int cap = 0;
  std::vector<int> idx;
  std::vector<double> val, lambda, r2;
  std::vector<int> nnz;
  std::vector<std::uint8_t> stop;
  void resize(std::int64_t m, int c) {
    cap = c;
    idx.resize(std::size_t(m) * c);
    val.resize(std::size_t(m) * c);
    lambda.resize(m);
    r2.resize(m);
    nnz.resize(m);
    stop.resize(m);
  }
  const int* index(std::int64_t i) const { return idx.data() + std::size_t(i) * cap; }
  const double* value(std::int64_t i) const { return val.data() + std::size_t(i) * cap; }
};

// Sparse-codes batches: one homotopy solver and one block of q = D'x per thread, Q = D'D shared.
// The q blocks are small GEMMs inside the parallel loop (Eigen runs them serially there), rather
// than one GEMM that Eigen would parallelise with its own spinning threads.
class Coder {
 public:
  static constexpr std::int64_t kChunk = 16;

  Coder(int threads, int K, int maxNonZeros, double lambda = 0, bool refit = false)
      : solvers_(threads), q_(threads), refit_(refit ? threads : 0) {
    for (HomotopySolver& s : solvers_) s.setMaxNonZeros(maxNonZeros).setLambda(lambda);
    for (Eigen::MatrixXd& q : q_) q.resize(K, kChunk);
  }
  int threads() const { return int(solvers_.size()); }

  // Q is shared, not copied: it must stay unchanged while `code` runs.
  void setGram(const Eigen::MatrixXd& Q) {
    for (HomotopySolver& s : solvers_) s.computeShared(Q);
  }

  // Codes columns 0..m-1 of X (atoms D, ν × K), ||x_i||² = bb[i], with ||x − αD|| ≤ relEps ||x||.
  void code(const Eigen::MatrixXd& D, const Eigen::MatrixXd& X, std::int64_t m, const double* bb, double relEps,
            CodeBatch& out) {
    parallelFor(0, (m + kChunk - 1) / kChunk, threads(), [&](std::int64_t c, int t) {
      HomotopySolver& s = solvers_[t];
      const std::int64_t first = c * kChunk, count = std::min(kChunk, m - first);
      Eigen::MatrixXd& q = q_[t];
      q.leftCols(count).noalias() = D.transpose() * X.middleCols(first, count);
      for (std::int64_t l = 0; l < count; ++l) {
        const std::int64_t i = first + l;
        s.setEpsilon(relEps * std::sqrt(std::max(bb[i], 0.0)));
        s.solve(q.col(l), bb[i]);
        int k = s.nonZeros();
        int* idx = out.idx.data() + std::size_t(i) * out.cap;
        double* val = out.val.data() + std::size_t(i) * out.cap;
        std::copy(s.activeSet(), s.activeSet() + k, idx);
        std::copy(s.activeValues(), s.activeValues() + k, val);
        out.r2[i] = s.residual() * s.residual();
        if (!refit_.empty() && k > 0) k = refitSupport(refit_[t], s.gram(), q.col(l), bb[i], idx, val, k, &out.r2[i]);
        out.nnz[i] = k;
        out.lambda[i] = s.lambda();
        out.stop[i] = std::uint8_t(s.stop());
      }
    });
  }

 private:
  struct Refit {
    NnlsSolver nnls;
    Eigen::MatrixXd Q;
    Eigen::VectorXd q, x;
  };
  // Non-negative least squares on the support the homotopy chose (the Lasso's shrinkage undone);
  // compacts the non-zeros left and returns their count. Allocates when the support size changes:
  // an `encode` option, not part of learning.
  static int refitSupport(Refit& r, const Eigen::MatrixXd& Q, const Eigen::Ref<const Eigen::VectorXd>& q, double bb,
                          int* idx, double* val, int k, double* r2) {
    r.Q.resize(k, k);
    r.q.resize(k);
    for (int a = 0; a < k; ++a) {
      r.q[a] = q[idx[a]];
      for (int b = 0; b < k; ++b) r.Q(a, b) = Q(idx[a], idx[b]);
    }
    r.x = Eigen::Map<const Eigen::VectorXd>(val, k);
    r.nnls.compute(r.Q);
    r.nnls.solve(r.q, r.x, true);
    *r2 = std::max(0.0, bb - 2 * r.q.dot(r.x) + r.x.dot(r.Q * r.x));
    int n = 0;
    for (int a = 0; a < k; ++a)
      if (r.x[a] > 0) idx[n] = idx[a], val[n] = r.x[a], ++n;
    return n;
  }

  std::vector<HomotopySolver> solvers_;
  std::vector<Eigen::MatrixXd> q_;
  std::vector<Refit> refit_;
};

// Q = D'D by column blocks in parallel (same reason as above).
void gram(const Eigen::MatrixXd& D, Eigen::MatrixXd& Q, int threads) {
  const Eigen::Index K = D.cols();
  Q.resize(K, K);
  constexpr Eigen::Index block = 64;
  parallelFor(0, (K + block - 1) / block, threads, [&](std::int64_t b, int) {
    const Eigen::Index first = b * block, count = std::min(block, K - first);
    Q.middleCols(first, count).noalias() = D.transpose() * D.middleCols(first, count);
  });
}

double seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

// Mairal et al. 2010, §3.4.3: weight of the past statistics after mini-batch t of size η.
double forgetting(std::int64_t t, std::int64_t eta) {
  const double th = t < eta ? double(t) * eta : double(eta) * eta + double(t) - eta;
  return (th + 1 - eta) / (th + 1);
}

void loadColumn(const float* sample, int nu, Eigen::Ref<Eigen::VectorXd> col) {
  for (int m = 0; m < nu; ++m) col[m] = sample[m];
}

}  // namespace

int updateAtoms(Eigen::Ref<Eigen::MatrixXd> D, const Eigen::Ref<const Eigen::MatrixXd>& A,
                const Eigen::Ref<const Eigen::MatrixXd>& B, int maxSweeps, double tolerance) {
  const Eigen::Index K = D.cols(), nu = D.rows();
  require(A.rows() == K && A.cols() == K, "updateAtoms: A must be ", K, "x", K, ", got ", A.rows(), "x", A.cols());
  require(B.rows() == nu && B.cols() == K, "updateAtoms: B must be ", nu, "x", K, ", got ", B.rows(), "x", B.cols());
  require(maxSweeps >= 0, "updateAtoms: sweeps must be >= 0, got ", maxSweeps);
  if (K == 0 || maxSweeps == 0) return 0;
  const double maxDiag = A.diagonal().maxCoeff();
  if (!(maxDiag > 0)) return 0;
  const double unused = 1e-12 * maxDiag;
  Eigen::VectorXd u(nu), old(nu);
  int sweeps = 0;
  while (sweeps < maxSweeps) {
    double moved = 0;
    for (Eigen::Index j = 0; j < K; ++j) {
      const double ajj = A(j, j);
      if (!(ajj > unused)) continue;
      // Block minimiser of ½ tr(D'DA) − tr(D'B) in d_j: d_j + (b_j − D a_j)/a_jj, then projected
      // onto {d ≥ 0, ||d|| ≤ 1} (clipping then scaling is the exact projection onto that set).
      u.noalias() = D * A.col(j);
      old = D.col(j);
      u = (old + (B.col(j) - u) / ajj).cwiseMax(0.0);
      const double norm = u.norm();
      if (norm > 1) u /= norm;
      moved = std::max(moved, (u - old).norm());
      D.col(j) = u;
    }
    ++sweeps;
    if (moved <= tolerance) break;
  }
  return sweeps;
}

double surrogateObjective(const Eigen::Ref<const Eigen::MatrixXd>& D, const Eigen::Ref<const Eigen::MatrixXd>& A,
                          const Eigen::Ref<const Eigen::MatrixXd>& B) {
  require(A.rows() == D.cols() && A.cols() == D.cols() && B.rows() == D.rows() && B.cols() == D.cols(),
          "surrogateObjective: sizes of D (", D.rows(), "x", D.cols(), "), A (", A.rows(), "x", A.cols(), ") and B (",
          B.rows(), "x", B.cols(), ") do not match");
  const Eigen::MatrixXd Q = D.transpose() * D;
  return 0.5 * Q.cwiseProduct(A).sum() - D.cwiseProduct(B).sum();
}

Dictionary learnDictionary(const TrainingSet& set, const LearnOptions& opt) {
  const std::int64_t n = set.size();
  const int nu = set.nu(), K = opt.atoms;
  require(n > 0, "learnDictionary: the training set is empty (no LTF survived the pooling?)");
  require(K >= 1, "learnDictionary: atoms must be >= 1, got ", K);
  require(opt.epsilon >= 0 && opt.epsilon < 1, "learnDictionary: epsilon (relative residual) must be in [0, 1), got ",
          opt.epsilon);
  require(opt.maxNonZeros >= 0, "learnDictionary: max_nonzeros must be >= 0 (0 = no cap), got ", opt.maxNonZeros);
  require(opt.epsilon > 0 || opt.maxNonZeros > 0,
          "learnDictionary: give epsilon > 0 or max_nonzeros > 0, or every code runs to an exact fit");
  require(opt.batchSize >= 0, "learnDictionary: batch size must be >= 0 (0 = full batch), got ", opt.batchSize);
  require(opt.epochs >= 1, "learnDictionary: epochs must be >= 1, got ", opt.epochs);
  require(opt.tolerance >= 0, "learnDictionary: tolerance must be >= 0, got ", opt.tolerance);
  require(opt.sweeps >= 1 && opt.fullBatchSweeps >= 1, "learnDictionary: sweeps must be >= 1");
  require(opt.evaluationSize >= 0, "learnDictionary: evaluation size must be >= 0, got ", opt.evaluationSize);
  const auto start = std::chrono::steady_clock::now();
  const bool full = opt.batchSize == 0 || opt.batchSize >= n;
  const std::int64_t eta = full ? n : opt.batchSize;
  const std::int64_t batches = (n + eta - 1) / eta;
  const int threads = resolveThreads(opt.threads);
  // A code has at most rank(Q) ≤ ν non-zeros (dependent atoms are skipped), whatever the cap.
  const int cap = std::min({K, nu, opt.maxNonZeros > 0 ? opt.maxNonZeros : K});
  SplitMix64 rng(opt.seed);

  // Initialise from K distinct random training vectors (repeats, perturbed, if there are fewer).
  std::vector<std::int64_t> order(n);
  std::iota(order.begin(), order.end(), std::int64_t(0));
  rng.shuffle(order);
  Eigen::MatrixXd D(nu, K);
  for (int k = 0; k < K; ++k) {
    loadColumn(set.sample(order[k % n]), nu, D.col(k));
    if (k >= n)
      for (int m = 0; m < nu; ++m) D(m, k) += 0.1 * rng.uniform() / std::sqrt(double(nu));
    D.col(k).normalize();
  }

  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(K, K), B = Eigen::MatrixXd::Zero(nu, K);
  Eigen::MatrixXd Ab(K, K), Bb(nu, K), X(nu, eta), Q;
  gram(D, Q, threads);
  std::vector<double> bb(eta);
  CodeBatch codes;
  codes.resize(eta, cap);
  Coder coder(threads, K, cap);
  std::vector<std::int64_t> usage(K);
  // The worst-represented vectors of an epoch (a min-heap on the residual), to re-seed atoms with.
  using Worst = std::pair<double, std::int64_t>;
  std::priority_queue<Worst, std::vector<Worst>, std::greater<Worst>> worst;

  ProgressTracker tracker(std::int64_t(opt.epochs) * batches, opt.progress);
  std::vector<LearningRecord> history;
  std::int64_t t = 0;
  bool converged = false;
  int totalReseeded = 0;
  for (int epoch = 1; epoch <= opt.epochs; ++epoch) {
    if (!full) rng.shuffle(order);
    double sumUpd = 0, sumL1 = 0, sumLambda = 0, sumNnz = 0, sumBB = 0, sumRR = 0;
    std::fill(usage.begin(), usage.end(), 0);
    while (!worst.empty()) worst.pop();
    for (std::int64_t first = 0; first < n; first += eta) {
      const std::int64_t m = std::min(eta, n - first);
      for (std::int64_t i = 0; i < m; ++i) {
        loadColumn(set.sample(order[first + i]), nu, X.col(i));
        bb[i] = X.col(i).squaredNorm();
      }
      coder.setGram(Q);
      coder.code(D, X, m, bb.data(), opt.epsilon, codes);

      Ab.setZero();
      Bb.setZero();
      double batchBB = 0;
      for (std::int64_t i = 0; i < m; ++i) {
        const int k = codes.nnz[i];
        const int* ix = codes.index(i);
        const double* v = codes.value(i);
        double l1 = 0;
        for (int p = 0; p < k; ++p) {
          l1 += v[p];
          ++usage[ix[p]];
          Bb.col(ix[p]).noalias() += v[p] * X.col(i);
          for (int q = 0; q < k; ++q) Ab(ix[q], ix[p]) += v[p] * v[q];
        }
        sumRR += codes.r2[i];
        sumLambda += codes.lambda[i];
        sumL1 += l1;
        sumNnz += k;
        batchBB += bb[i];
        worst.emplace(codes.r2[i], order[first + i]);
        if (std::int64_t(worst.size()) > K) worst.pop();
      }
      sumBB += batchBB;
      ++t;
      const double beta = full ? 0.0 : forgetting(t, eta);
      A *= beta;
      A += Ab;
      B *= beta;
      B += Bb;
      updateAtoms(D, A, B, full ? opt.fullBatchSweeps : opt.sweeps, full ? 1e-7 : 0.0);
      gram(D, Q, threads);
      // The batch's residual with the same codes and the updated atoms: ½Σ||x||² + ½ tr(Q Ab) − tr(D'Bb).
      sumUpd += 0.5 * batchBB + 0.5 * Q.cwiseProduct(Ab).sum() - D.cwiseProduct(Bb).sum();
      tracker.advance(1);
      tracker.throwIfCancelled("learnDictionary");
    }

    LearningRecord rec;
    rec.epoch = epoch;
    rec.samples = n;
    rec.objective = 0.5 * sumRR / double(n);
    rec.updated = sumUpd / double(n);
    rec.l1 = sumL1 / double(n);
    rec.lambda = sumLambda / double(n);
    rec.nonZeros = sumNnz / double(n);
    rec.snrDb = sumRR > 0 ? 10 * std::log10(sumBB / sumRR) : std::numeric_limits<double>::infinity();
    if (!history.empty()) {
      // Settled when neither the fit nor the sparsity moves any more.
      const LearningRecord& prev = history.back();
      converged = std::abs(rec.objective - prev.objective) <= opt.tolerance * prev.objective &&
                  std::abs(rec.l1 - prev.l1) <= opt.tolerance * prev.l1;
    }
    if (!converged && epoch < opt.epochs) {
      // Re-seed atoms no code used, and the second of each near-duplicate pair, with the
      // worst-represented vectors of the epoch (Mairal et al.'s and SPAMS' "clean" step).
      std::vector<char> reseed(K, 0);
      for (int k = 0; k < K; ++k) reseed[k] = usage[k] == 0;
      for (int i = 0; i < K; ++i) {
        if (reseed[i]) continue;
        for (int j = i + 1; j < K; ++j)
          if (!reseed[j] && Q(i, j) > 0.995 * std::sqrt(Q(i, i) * Q(j, j))) reseed[j] = 1;
      }
      std::vector<std::int64_t> candidates;
      while (!worst.empty()) candidates.push_back(worst.top().second), worst.pop();
      std::reverse(candidates.begin(), candidates.end());  // worst first
      std::size_t next = 0;
      for (int k = 0; k < K; ++k) {
        if (!reseed[k]) continue;
        const std::int64_t s = next < candidates.size() ? candidates[next++] : std::int64_t(rng.below(n));
        loadColumn(set.sample(s), nu, D.col(k));
        D.col(k).normalize();
        A.row(k).setZero();
        A.col(k).setZero();
        B.col(k).setZero();
        ++rec.reseeded;
      }
      if (rec.reseeded) gram(D, Q, threads);
      totalReseeded += rec.reseeded;
    }
    rec.seconds = seconds(start);
    history.push_back(rec);
    if (converged) break;
  }
  tracker.finish();

  // An atom the projection emptied cannot be normalised to unit mass: give it a training vector.
  bool replaced = false;
  for (int k = 0; k < K; ++k)
    if (!(D.col(k).sum() > 0)) {
      loadColumn(set.sample(std::int64_t(rng.below(n))), nu, D.col(k));
      D.col(k).normalize();
      replaced = true;
    }
  if (replaced) gram(D, Q, threads);

  // Final report: code (a sample of) the training set with the final atoms.
  const std::int64_t evalN = opt.evaluationSize > 0 ? std::min(n, opt.evaluationSize) : n;
  if (evalN < n) rng.shuffle(order);
  else std::iota(order.begin(), order.end(), std::int64_t(0));
  coder.setGram(Q);
  double evBB = 0, evRR = 0, evNnz = 0, evMet = 0;
  for (std::int64_t first = 0; first < evalN; first += eta) {
    const std::int64_t m = std::min(eta, evalN - first);
    for (std::int64_t i = 0; i < m; ++i) {
      loadColumn(set.sample(order[first + i]), nu, X.col(i));
      bb[i] = X.col(i).squaredNorm();
    }
    coder.code(D, X, m, bb.data(), opt.epsilon, codes);
    for (std::int64_t i = 0; i < m; ++i) {
      evBB += bb[i];
      evRR += codes.r2[i];
      evNnz += codes.nnz[i];
      evMet += codes.r2[i] <= opt.epsilon * opt.epsilon * bb[i] * (1 + 1e-9);
    }
  }

  std::vector<float> atoms(std::size_t(K) * nu);
  for (int k = 0; k < K; ++k)
    for (int m = 0; m < nu; ++m) atoms[std::size_t(k) * nu + m] = float(std::max(0.0, D(m, k)));
  Metadata md;
  md["material"] = opt.material;
  md["method"] = std::string("algorithm-1: positive-lasso homotopy coding + block-coordinate update");
  md["schedule"] = std::string(full ? "full-batch" : "online-minibatch");
  md["nu"] = std::int64_t(nu);
  md["support"] = std::int64_t(set.support);
  md["shift"] = std::int64_t(set.shift);
  md["threshold"] = set.threshold;
  md["connectivity"] = std::int64_t(int(set.connectivity));
  md["training_size"] = std::int64_t(n);
  md["training_ltfs"] = set.ltfs;
  md["training_kept"] = set.kept;
  md["training_pooled"] = set.pooled;
  md["epsilon"] = opt.epsilon;
  md["max_nonzeros"] = std::int64_t(opt.maxNonZeros);
  md["batch_size"] = std::int64_t(eta);
  md["epochs"] = std::int64_t(history.size());
  md["iterations"] = std::int64_t(t);
  md["converged"] = std::int64_t(converged);
  md["objective"] = history.back().objective;
  md["reseeded"] = std::int64_t(totalReseeded);
  md["evaluated"] = std::int64_t(evalN);
  md["snr_db"] = evRR > 0 ? 10 * std::log10(evBB / evRR) : std::numeric_limits<double>::infinity();
  md["residual"] = evBB > 0 ? std::sqrt(evRR / evBB) : 0.0;
  md["mean_nonzeros"] = evNnz / double(evalN);
  md["epsilon_met"] = evMet / double(evalN);
  md["seed"] = std::int64_t(opt.seed);
  md["seconds"] = seconds(start);
  md["library_version"] = std::string(version());
  Dictionary dict = Dictionary::fromAtoms(set.window, std::move(atoms), std::move(md));
  dict.history() = std::move(history);
  return dict;
}

Dictionary learnDictionary(const std::vector<const Ltm*>& ltms, const TrainingSetOptions& pooling,
                           const LearnOptions& options) {
  const TrainingSet set = buildTrainingSet(ltms, pooling);
  return learnDictionary(set, options);
}

std::vector<float> encode(const Dictionary& dict, const float* signals, std::int64_t count, const CodingOptions& opt,
                          CodingReport* report) {
  require(!dict.empty(), "encode: the dictionary is empty");
  require(count >= 0, "encode: negative signal count ", count);
  require(opt.epsilon >= 0, "encode: epsilon must be >= 0, got ", opt.epsilon);
  require(opt.maxNonZeros >= 0, "encode: max_nonzeros must be >= 0 (0 = no cap), got ", opt.maxNonZeros);
  require(opt.lambda >= 0, "encode: lambda must be >= 0, got ", opt.lambda);
  const int K = dict.size(), nu = dict.nu();
  Eigen::VectorXd norms;
  const Eigen::MatrixXd D = dict.unitL2Atoms(&norms);
  const int threads = resolveThreads(opt.threads);
  const int cap = std::min({K, nu, opt.maxNonZeros > 0 ? opt.maxNonZeros : K});  // as in learnDictionary
  Eigen::MatrixXd Q;
  gram(D, Q, threads);
  Coder coder(threads, K, cap, opt.lambda, opt.refit);
  coder.setGram(Q);
  if (report) {
    report->lambda.assign(count, 0);
    report->residual.assign(count, 0);
    report->nonZeros.assign(count, 0);
    report->stop.assign(count, HomotopySolver::Stop::Zero);
  }
  std::vector<float> out(std::size_t(count) * K, 0.f);
  constexpr std::int64_t block = 4096;
  Eigen::MatrixXd X(nu, std::min(block, std::max<std::int64_t>(count, 1)));
  std::vector<double> bb(X.cols());
  CodeBatch codes;
  codes.resize(X.cols(), cap);
  for (std::int64_t first = 0; first < count; first += block) {
    const std::int64_t m = std::min(block, count - first);
    for (std::int64_t i = 0; i < m; ++i) {
      loadColumn(signals + std::size_t(first + i) * nu, nu, X.col(i));
      bb[i] = X.col(i).squaredNorm();
    }
    coder.code(D, X, m, bb.data(), opt.epsilon, codes);
    for (std::int64_t i = 0; i < m; ++i) {
      float* row = out.data() + std::size_t(first + i) * K;
      for (int p = 0; p < codes.nnz[i]; ++p) {
        const int k = codes.index(i)[p];
        row[k] = float(codes.value(i)[p] / norms[k]);  // unit-l2 atom k = unit-mass atom k / ||·||₂
      }
      if (report) {
        report->lambda[first + i] = codes.lambda[i];
        report->residual[first + i] = std::sqrt(codes.r2[i]);
        report->nonZeros[first + i] = codes.nnz[i];
        report->stop[first + i] = HomotopySolver::Stop(codes.stop[i]);
      }
    }
  }
  return out;
}

}  // namespace vitrail
