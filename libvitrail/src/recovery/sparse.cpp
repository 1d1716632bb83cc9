// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/sparse.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <mutex>
#include <unordered_map>

#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"
#include "vitrail/solvers/l1ball.h"
#include "row_pruning.h"
#include "working_set.h"

namespace vitrail {

const char* shiftModeName(ShiftMode mode) {
  switch (mode) {
    case ShiftMode::Auto: return "auto";
    case ShiftMode::Average: return "average";
    case ShiftMode::Joint: return "joint";
  }
  return "?";
}

ShiftMode shiftModeFromName(const std::string& name) {
  for (ShiftMode m : {ShiftMode::Auto, ShiftMode::Average, ShiftMode::Joint})
    if (name == shiftModeName(m)) return m;
  throw InvalidArgument("shift_mode must be 'auto', 'average' or 'joint', got '" + name + "'");
}

std::shared_ptr<const AtomSet> atomSetOf(const Dictionary& dict) {
  auto set = std::make_shared<AtomSet>();
  set->count = dict.size();
  set->window = dict.window();
  set->atoms = dict.atoms();
  set->metadata = dict.metadata();
  set->validate();
  return set;
}

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Capacity of a working set of atoms (per channel and configuration). Measured on
// bench_sparse.py's scale problem (K = 1024, P = 138 natural frames, 4.4 camera pixels per light
// pixel): 128 atoms refill constantly (the codes of one row of windows use ~90, a third new per
// window), 192 and 512 are slower than 384, which re-solves ~8 % of the pixels.
constexpr int kWorkingSetAtoms = 384;

// What one solve fits: a design dictionary over a window of width `width`, centred on the
// pixel's anchor displaced by (cx, cy); design atom j stands for `terms[j]` (atom, shift).
struct SolveConfig {
  int cx = 0, cy = 0;
  int width = 0;
  Eigen::MatrixXd design;       // K_s × width², row-major convention (atom j = row j)
  std::vector<CodeTerm> terms;  // per design atom: atom index and shift (weight unused)
  // The design row by row, and each row's sum (its mass when the window is on the plane): the
  // in-loop pruning reads a row's atoms one at a time, which the column-major design strides.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> byRow;
  std::vector<double> rowMass;
  void indexRows() {
    byRow = design;
    rowMass.assign(std::size_t(design.rows()), 0.0);
    for (std::int64_t j = 0; j < byRow.rows(); ++j)
      for (std::int64_t m = 0; m < byRow.cols(); ++m) rowMass[std::size_t(j)] += byRow(j, m);
  }
};

std::vector<SolveConfig> makeConfigs(const Dictionary& dict, int delta, ShiftMode mode) {
  const int wd = dict.window(), K = dict.size(), nu = wd * wd;
  Eigen::MatrixXd D(K, nu);
  for (int k = 0; k < K; ++k)
    for (int m = 0; m < nu; ++m) D(k, m) = dict.atom(k)[m];
  std::vector<SolveConfig> configs;
  if (delta == 0 || mode == ShiftMode::Average) {
    // Eq. (10) / (11) as in the Appendix: the dictionary on each translated window.
    for (int dy = -delta; dy <= delta; ++dy)
      for (int dx = -delta; dx <= delta; ++dx) {
        SolveConfig c;
        c.cx = dx;
        c.cy = dy;
        c.width = wd;
        c.design = D;
        c.terms.resize(K);
        for (int k = 0; k < K; ++k) c.terms[k] = CodeTerm{std::uint16_t(k), std::int8_t(dx), std::int8_t(dy), 0.f};
        configs.push_back(std::move(c));
      }
    return configs;
  }
  // Joint: every atom at every translation, embedded in the enlarged window.
  const int we = wd + 2 * delta, R = (2 * delta + 1) * (2 * delta + 1);
  SolveConfig c;
  c.width = we;
  c.design = Eigen::MatrixXd::Zero(std::int64_t(K) * R, we * we);
  c.terms.resize(std::size_t(K) * R);
  int j = 0;
  for (int dy = -delta; dy <= delta; ++dy)
    for (int dx = -delta; dx <= delta; ++dx)
      for (int k = 0; k < K; ++k, ++j) {
        for (int i = 0; i < wd; ++i)
          for (int jj = 0; jj < wd; ++jj) c.design(j, (i + delta + dy) * we + jj + delta + dx) = D(k, i * wd + jj);
        c.terms[j] = CodeTerm{std::uint16_t(k), std::int8_t(dx), std::int8_t(dy), 0.f};
      }
  configs.push_back(std::move(c));
  return configs;
}

struct WindowData {
  std::vector<Eigen::MatrixXd> ln;  // per slot plane: w² × P
  Eigen::MatrixXd gram;             // (S w²)², blocks L_s L_tᵀ
};

}  // namespace

Ltm recoverSparse(ConstStackView Y, ConstStackView L, const BandGeometry& g, const Dictionary& dict,
                  const SparseRecoveryOptions& opt, std::vector<double>* solvedMasses) {
  checkAcquisition(Y, L, g, "recover_sparse");
  require(!dict.empty(), "recover_sparse: the dictionary is empty");
  require(g.window() == dict.window(), "recover_sparse: the geometry's window is ", g.window(),
          " but the dictionary's atoms are ", dict.window(), "x", dict.window());
  require(opt.shift >= 0 && opt.shift <= 8, "recover_sparse: shift (delta) must be in [0, 8], got ", opt.shift);
  require(dict.size() <= 65536, "recover_sparse: at most 65536 atoms, got ", dict.size());
  const int C = Y.channels, P = Y.count;
  const int S = opt.coupled ? C : 1;
  require(!opt.coupled || C == 3, "recover_sparse: coupled colour (eq. 12) needs 3 channels, got ", C);
  if (opt.muRule == MuRule::Fixed)
    require(opt.mu >= 0 && !std::isnan(opt.mu), "recover_sparse: mu must be >= 0, got ", opt.mu);
  if (opt.muRule == MuRule::PerPixel) {
    require(opt.muMap.width() == g.camera().width && opt.muMap.height() == g.camera().height &&
                opt.muMap.channels() == C,
            "recover_sparse: the mu map is ", opt.muMap.width(), "x", opt.muMap.height(), "x", opt.muMap.channels(),
            ", expected ", g.camera().width, "x", g.camera().height, "x", C);
    for (float v : opt.muMap.pixels())
      require(v >= 0 && !std::isnan(v), "recover_sparse: the mu map holds a negative or NaN value (", v, ")");
  }
  require(opt.muScale > 0 && std::isfinite(opt.muScale), "recover_sparse: mu_scale must be positive, got ", opt.muScale);
  const std::size_t totalRows = std::size_t(g.cameraPixels()) * C * (opt.coupled ? C : 1);
  require(opt.solveOnly.empty() || opt.solveOnly.size() == totalRows, "recover_sparse: solve_only has ",
          opt.solveOnly.size(), " entries but the recovery has ", totalRows, " rows");
  require(opt.solveOnly.empty() || opt.muRule != MuRule::Auto,
          "recover_sparse: solve_only cannot be combined with mu='auto' (its second pass chooses the rows)");

  const LightSeries light(L, "recover_sparse");
  const WindowGroups groups(g);
  const float saturation = saturationLevel(Y, opt.saturation, "recover_sparse");
  const std::vector<int> distinct = distinctFrameIndices(L);
  // Auto: the joint cone needs data that out-number the material's support cells (v², from
  // the dictionary's provenance; ν/2 when unknown) to choose among translated atoms.
  int supportCells = g.nu() / 2;
  if (auto it = dict.metadata().find("support"); it != dict.metadata().end())
    if (const auto* v = std::get_if<std::int64_t>(&it->second); v && *v >= 1 && *v <= dict.window())
      supportCells = int(*v * *v);
  // Below that, translations only add freedom the data cannot pin down: Auto then fits the
  // centre window alone (bench/bench_recovery_choices.py measures every mode).
  // "The data" are the directions of light they resolve, not the frame count: natural light's
  // frames repeat one scene (P = 105 sky frames resolve ~20 directions).
  const int resolved = opt.shiftMode == ShiftMode::Auto && opt.shift > 0 ? std::min(P, resolvedDirections(light, g)) : P;
  const bool centreOnly = opt.shiftMode == ShiftMode::Auto && resolved <= supportCells;
  const ShiftMode shiftMode = opt.shiftMode != ShiftMode::Auto ? opt.shiftMode
                              : (resolved > supportCells ? ShiftMode::Joint : ShiftMode::Average);
  std::vector<SolveConfig> configs = makeConfigs(dict, centreOnly ? 0 : opt.shift, shiftMode);
  const int R = int(configs.size());
  const int wsw = configs.front().width, nus = wsw * wsw;
  const int Ks = int(configs.front().design.rows());
  const double termScale = shiftMode == ShiftMode::Average ? 1.0 / R : 1.0;
  const BandGeometry outGeometry = g.withWindow(dict.window() + 2 * opt.shift);
  const std::int64_t N = g.cameraPixels();
  const int Wc = g.camera().width;

  // Light plane of each slot: per-channel LTMs read channel c's plane, coupled ones all three.
  auto planeFor = [&](int c, int s) { return light.planeOf(opt.coupled ? s : c); };

  std::vector<std::vector<CodeTerm>> rows(std::size_t(N) * C * S);
  std::vector<double> firstMass;  // (N, C, S) masses of the uncapped pass (MuRule::Auto)
  std::vector<double> caps(std::size_t(N) * C * S, kInf);
  std::vector<char> resolve;  // rows the second pass must solve again (MuRule::Auto)
  if (opt.muRule == MuRule::Fixed) std::fill(caps.begin(), caps.end(), opt.mu);
  if (opt.muRule == MuRule::PerPixel)
    for (std::int64_t n = 0; n < N; ++n)
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < S; ++s) caps[(n * C + c) * S + s] = opt.muMap.pixels()[n * C + c];

  std::atomic<std::int64_t> solves{0}, failures{0}, fallbacks{0}, missing{0}, saturated{0};
  // Windows' conditioning, judged once (the first pass meets every window a later one does).
  std::atomic<std::int64_t> windowsJudged{0}, illConditioned{0}, uniformUnseen{0};
  bool judgeWindows = true;
  double maxKkt = 0, maxCondition = 0, minUniformSeen = 1;
  std::mutex mergeMutex;
  const int passes = opt.muRule == MuRule::Auto ? 2 : 1;
  // Pruning (opt.prune) runs in the solves' loop, on the quadratic each solve leaves in its
  // solver (row_pruning.h), wherever a row's terms all come from one solve (R = 1). Eq. (11)'s
  // average of translated windows combines R solves a row; it is pruned in a pass of its own
  // (prune_codes, on the data), which reports the last 1/(passes + 1) of the progress.
  const bool pruneInLoop = opt.prune && R == 1;
  const bool prunePass = opt.prune && !pruneInLoop;
  const int stages = passes + (prunePass ? 1 : 0);
  CodePruningOptions pruning = opt.pruning;
  pruning.saturation = saturation;
  const int pruneResolved = pruneInLoop ? resolvedDirections(light, outGeometry) : 0;
  const bool pruneEliminate = pruning.minResolvedFraction <= 0 ||
                              pruneResolved >= pruning.minResolvedFraction * std::min(P, outGeometry.nu());
  // Per (pixel, channel), from the row's final solve: terms before pruning, the refit's RSS
  // increase (NaN: none) and the weight bits (−1: no terms). Summed in row order at the end, so
  // the metadata do not depend on the schedule.
  std::vector<std::int64_t> rowTermsBefore(pruneInLoop ? std::size_t(N) * C : 0, 0);
  std::vector<double> rowRssIncrease(pruneInLoop ? std::size_t(N) * C : 0, kNaN);
  std::vector<int> rowBits(pruneInLoop ? std::size_t(N) * C : 0, -1);
  ProgressTracker progress(N * stages, opt.progress);
  const int nthreads = resolveThreads(opt.threads);

  struct Workspace {
    std::vector<L1BallSolver> solvers;  // one per configuration (its column cache stays warm)
    std::vector<detail::AtomWorkingSet> sets;  // per (channel, configuration), when used
    std::unordered_map<std::int64_t, WindowData> cache;
    Eigen::VectorXd y, bs, q, alpha, muv;  // bs: L_n y per slot
    std::vector<Eigen::VectorXd> previous;  // per (channel, config): last code
    Eigen::MatrixXd lnMasked, gramMasked;
    std::vector<char> usable;
    // In-loop pruning: the solved row's terms, their (slot, design atom) and its quadratic.
    std::vector<CodeTerm> raw;
    std::vector<std::pair<int, int>> rawVars;
    std::vector<int> solverVars, nonzero;
    std::vector<char> inside;  // window cells on the light plane (the terms' on-plane mass)
    detail::RowProblem row;
    detail::RowPruner pruner;
    detail::PrunedRow pruned;
    double maxCondition = 0, minUniformSeen = 1;
  };
  // Column generation (working_set.h) pays when the design is much larger than what a window's
  // codes use; below the set's capacity it would only add the checks.
  const bool useSet = opt.workingSet && Ks > kWorkingSetAtoms;
  if (pruneInLoop || useSet)
    for (SolveConfig& cfg : configs) cfg.indexRows();
  std::vector<dense::RowPanelsF> designScreens(useSet ? R : 0);  // shared by the sets of every thread
  for (std::size_t r = 0; r < designScreens.size(); ++r) {
    const Eigen::MatrixXd& d = configs[r].design;
    designScreens[r].assign(d.data(), d.rows(), d.cols(), d.rows());
  }
  std::vector<Workspace> work(nthreads);
  for (auto& w : work) {
    w.solvers.resize(R);
    for (int r = 0; r < R; ++r) {
      w.solvers[r].setDictionary(configs[r].design, S);
      w.solvers[r].setTolerance(opt.tolerance);
    }
    if (useSet) {
      w.sets.resize(std::size_t(C) * R);
      for (int c = 0; c < C; ++c)
        for (int r = 0; r < R; ++r)
          w.sets[std::size_t(c) * R + r].init(configs[r].design, configs[r].byRow.data(), designScreens[r], S, opt.tolerance,
                                              kWorkingSetAtoms);
    }
    w.bs.resize(std::int64_t(S) * nus);
    w.y.resize(P);
    w.q.resize(std::int64_t(Ks) * S);
    w.alpha.resize(std::int64_t(Ks) * S);
    w.muv.resize(S);
    w.previous.assign(std::size_t(C) * R, Eigen::VectorXd::Zero(std::int64_t(Ks) * S));
  }

  auto windowData = [&](Workspace& w, int ax, int ay, int c) -> WindowData& {
    // Key: window centre and the first slot's plane (per-channel mode) or "all" (coupled).
    const int planeKey = opt.coupled ? 0 : planeFor(c, 0);
    const std::int64_t key = ((std::int64_t(ay) + 64) * (g.light().width + 128) + (ax + 64)) * 8 + planeKey;
    auto it = w.cache.find(key);
    if (it != w.cache.end()) return it->second;
    WindowData& d = w.cache[key];
    d.ln.resize(S);
    for (int s = 0; s < S; ++s) gatherWindow(light, planeFor(c, s), g, ax, ay, wsw, d.ln[s]);
    Eigen::MatrixXd stacked(std::int64_t(S) * nus, P);
    for (int s = 0; s < S; ++s) stacked.middleRows(std::int64_t(s) * nus, nus) = d.ln[s];
    d.gram.setZero(stacked.rows(), stacked.rows());
    d.gram.selfadjointView<Eigen::Lower>().rankUpdate(stacked);
    d.gram.triangularView<Eigen::StrictlyUpper>() = d.gram.transpose();
    if (judgeWindows) {
      // Slots that read one plane (coupled codes under white light) are one measurement: the
      // slots are interchangeable there, which relighting by white light never sees.
      std::vector<int> planes, slots;
      for (int s = 0; s < S; ++s)
        if (std::find(planes.begin(), planes.end(), planeFor(c, s)) == planes.end()) {
          planes.push_back(planeFor(c, s));
          slots.push_back(s);
        }
      Eigen::MatrixXd judged;
      if (slots.size() < std::size_t(S)) {
        judged.resize(std::int64_t(slots.size()) * nus, P);
        for (std::size_t i = 0; i < slots.size(); ++i) judged.middleRows(std::int64_t(i) * nus, nus) = d.ln[slots[i]];
      }
      const bool all = slots.size() == std::size_t(S);
      const WindowJudgement j = judgeWindow(all ? stacked : judged, distinct, all ? &d.gram : nullptr);
      ++windowsJudged;
      if (j.condition > kIllConditionedCodes) ++illConditioned;
      if (j.uniformSeen < kUniformLightUnseen) ++uniformUnseen;
      w.maxCondition = std::max(w.maxCondition, j.condition);
      w.minUniformSeen = std::min(w.minUniformSeen, j.uniformSeen);
    }
    return d;
  };

  // The cap a row's refit honours: the solve's, except auto's outliers-only caps (the other rows
  // of its second pass are solved at their own first-fit mass, which is no constraint).
  auto pruneCap = [&](std::size_t i) {
    if (opt.muRule == MuRule::Fixed || opt.muRule == MuRule::PerPixel) return caps[i];
    if (opt.muRule == MuRule::Auto && !resolve.empty() && resolve[i]) return caps[i];
    return kInf;
  };
  // Prunes the row (pixel, channel c) that the last solve (over `set`, or `solver` when null)
  // produced: the solution in w.alpha, its data in w.bs / w.y. Writes rows[base .. base + S).
  auto pruneSolved = [&](Workspace& w, const SolveConfig& cfg, detail::AtomWorkingSet* set, L1BallSolver& solver,
                         int px, int py, int c, std::size_t base, int frames) {
    detail::RowProblem& rp = w.row;
    w.raw.clear();
    w.rawVars.clear();
    rp.slot.clear();
    rp.cap.assign(S, kInf);
    rp.capped = false;
    // The solution's non-zeros, ascending: the working set knows them; a solve over the whole
    // design is scanned.
    const std::vector<int>* nonzero = set ? &set->support() : &w.nonzero;
    if (!set) {
      w.nonzero.clear();
      for (int i = 0; i < S * Ks; ++i)
        if (w.alpha[i] > 0) w.nonzero.push_back(i);
    }
    std::size_t at = 0;
    for (int s = 0; s < S; ++s) {
      const std::size_t first = at;
      while (at < nonzero->size() && (*nonzero)[at] < (s + 1) * Ks) ++at;
      // The negligible weights go first, as the unpruned path drops them (dropBelow).
      float top = 0;
      for (std::size_t i = first; i < at; ++i) top = std::max(top, float(w.alpha[(*nonzero)[i]]));
      const float cut = float(opt.dropBelow) * top;
      for (std::size_t i = first; i < at; ++i) {
        const int j = (*nonzero)[i] - s * Ks;
        const double a = w.alpha[(*nonzero)[i]];
        if (!(a > 0) || !(float(a) > cut)) continue;
        CodeTerm term = cfg.terms[j];
        term.weight = float(a);
        w.raw.push_back(term);
        w.rawVars.emplace_back(s, j);
        rp.slot.push_back(s);
      }
      rp.cap[s] = pruneCap(base + s);
      rp.capped = rp.capped || std::isfinite(rp.cap[s]);
    }
    const std::size_t pc = std::size_t(py) * Wc + px;
    const std::size_t rowId = pc * C + c;
    const int n = int(w.raw.size());
    rowTermsBefore[rowId] = n;
    for (int s = 0; s < S; ++s) rows[base + s].clear();
    rowRssIncrease[rowId] = kNaN;
    rowBits[rowId] = -1;
    if (n == 0) return;
    if (set) {
      set->supportGram(w.rawVars, rp.Q);
    } else {
      w.solverVars.resize(std::size_t(n));
      for (int e = 0; e < n; ++e) w.solverVars[e] = w.rawVars[e].first * Ks + w.rawVars[e].second;
      solver.gramBlock(w.solverVars.data(), n, rp.Q);
    }
    // q = B y and the on-plane masses, from the design rows (ν each).
    // Design cell (ci, cj) is output cell (ci + off, cj + off): the centre window alone (auto's
    // choice when the data resolve few directions) sits inside the enlarged output window.
    const Anchor a = outGeometry.anchor(px, py);
    const int off = (outGeometry.window() - wsw) / 2;
    w.inside.resize(std::size_t(nus));
    bool allInside = true;
    for (int ci = 0; ci < wsw; ++ci)
      for (int cj = 0; cj < wsw; ++cj) {
        const bool in = outGeometry.cellInside(a, ci + off, cj + off);
        w.inside[std::size_t(ci) * wsw + cj] = in;
        allInside = allInside && in;
      }
    rp.q.resize(n);
    rp.weights.resize(n);
    for (int e = 0; e < n; ++e) rp.weights[e] = w.raw[std::size_t(e)].weight;
    rp.h.assign(std::size_t(n), 0.0);
    for (int e = 0; e < n; ++e) {
      const auto [s, j] = w.rawVars[e];
      const double* d = cfg.byRow.row(j).data();
      const double* b = w.bs.data() + std::int64_t(s) * nus;
      double q = 0;
      for (int m = 0; m < nus; ++m) q += d[m] * b[m];
      rp.q[e] = q;
      double h = 0;
      if (allInside) {
        h = cfg.rowMass[std::size_t(j)];
      } else {
        for (int m = 0; m < nus; ++m)
          if (w.inside[std::size_t(m)]) h += d[m];
      }
      rp.h[std::size_t(e)] = h;
    }
    rp.yy = w.y.squaredNorm();
    rp.frames = frames;
    w.pruner.prune(rp, S, pruneEliminate, pruning, w.pruned);
    if (w.pruned.hasRss) rowRssIncrease[rowId] = w.pruned.rssIncrease;
    rowBits[rowId] = w.pruned.bits;
    for (const auto& [e, weight] : w.pruned.kept) {
      CodeTerm term = w.raw[std::size_t(e)];
      term.weight = weight;
      rows[base + std::size_t(rp.slot[std::size_t(e)])].push_back(term);
    }
  };

  auto runPass = [&](bool capped) {
    // The rows this pass solves: auto's second pass the outliers, a caller's `solveOnly` its
    // rows; null: every row.
    const std::vector<char>* only = capped && !resolve.empty() ? &resolve
                                    : !opt.solveOnly.empty()   ? &opt.solveOnly
                                                               : nullptr;
    parallelFor(0, groups.rowCount(), nthreads, [&](std::int64_t row, int t) {
      if (progress.cancelled()) return;
      Workspace& w = work[t];
      w.cache.clear();  // rows are independent tasks; keep memory bounded
      for (auto& p : w.previous) p.setZero();
      // Each row starts its working sets empty: what a thread solved before must not shape this
      // row's path (the result would depend on the thread count and the schedule).
      for (auto& set : w.sets) set.clear();
      double localKkt = 0;
      std::int64_t done = 0;
      for (const WindowGroup& grp : groups.row(row)) {
        if (only) {
          // A window none of whose rows is solved costs nothing (not even its Gram).
          bool any = false;
          for (int k = 0; k < grp.count && !any; ++k)
            for (std::size_t i = 0; i < std::size_t(C) * S && !any; ++i)
              any = (*only)[std::size_t(groups.pixel(grp, k)) * C * S + i];
          if (!any) {
            done += grp.count;
            continue;
          }
        }
        for (int r = 0; r < R; ++r) {
          const SolveConfig& cfg = configs[r];
          L1BallSolver& solver = w.solvers[r];
          const Eigen::MatrixXd* loaded = nullptr;
          for (int c = 0; c < C; ++c) {
            // Channels sharing a plane share the window, and so the solver's column cache.
            WindowData& wd = windowData(w, grp.anchor.x + cfg.cx, grp.anchor.y + cfg.cy, c);
            detail::AtomWorkingSet* set = useSet ? &w.sets[std::size_t(c) * R + r] : nullptr;
            if (set)
              set->beginWindow(wd.gram);
            else if (loaded != &wd.gram)
              solver.computeWindow(wd.gram);
            loaded = &wd.gram;
            for (int k = 0; k < grp.count; ++k) {
              const std::int64_t pix = groups.pixel(grp, k);
              const int px = int(pix % Wc), py = int(pix / Wc);
              const std::size_t base = (std::size_t(pix) * C + c) * S;
              if (only) {
                // Only the rows this pass solves (auto's second pass: those whose first-fit mass
                // was capped).
                bool any = false;
                for (int s = 0; s < S; ++s) any |= bool((*only)[base + s]);
                if (!any) continue;
              }
              const ObservationGaps gaps = gatherObservation(Y, px, py, c, saturation, w.y, w.usable);
              const bool complete = !gaps.any();
              if (!complete) {
                // Leave the missing and saturated frames out of this pixel's fit only.
                if (r == 0 && judgeWindows) {
                  missing += gaps.nonFinite > 0;
                  saturated += gaps.saturated;
                }
                Eigen::MatrixXd stacked(std::int64_t(S) * nus, P);
                for (int s = 0; s < S; ++s) stacked.middleRows(std::int64_t(s) * nus, nus) = wd.ln[s];
                for (int p = 0; p < P; ++p)
                  if (!w.usable[std::size_t(p)]) stacked.col(p).setZero();
                w.gramMasked.setZero(stacked.rows(), stacked.rows());
                w.gramMasked.selfadjointView<Eigen::Lower>().rankUpdate(stacked);
                w.gramMasked.triangularView<Eigen::StrictlyUpper>() = w.gramMasked.transpose();
                if (set)
                  set->setGram(w.gramMasked);
                else
                  solver.computeWindow(w.gramMasked);
              }
              for (int s = 0; s < S; ++s) w.bs.segment(std::int64_t(s) * nus, nus).noalias() = wd.ln[s] * w.y;
              for (int s = 0; s < S; ++s) w.muv[s] = capped ? caps[base + s] : kInf;
              Eigen::VectorXd& prev = w.previous[std::size_t(c) * R + r];
              w.alpha = prev;
              SolverInfo info;
              const int frames = P - gaps.nonFinite - gaps.saturated;
              if (set) {
                info = set->solve(w.bs, w.muv, w.alpha, opt.warmStart);
                if (set->usedFallback()) ++fallbacks;
                localKkt = std::max(localKkt, set->kktViolation());
                if (pruneInLoop) pruneSolved(w, cfg, set, solver, px, py, c, base, frames);
                if (!complete) set->setGram(wd.gram);
              } else {
                for (int s = 0; s < S; ++s)
                  w.q.segment(std::int64_t(s) * Ks, Ks).noalias() = cfg.design * w.bs.segment(std::int64_t(s) * nus, nus);
                info = solver.solve(w.q, w.muv, w.alpha, opt.warmStart);
                if (solver.usedFallback()) ++fallbacks;
                localKkt = std::max(localKkt, solver.kktViolation());
                if (pruneInLoop) pruneSolved(w, cfg, nullptr, solver, px, py, c, base, frames);
                if (!complete) solver.computeWindow(wd.gram);
              }
              ++solves;
              if (info != SolverInfo::Success) ++failures;
              prev = w.alpha;
              if (!capped && opt.muRule == MuRule::Auto)
                for (int s = 0; s < S; ++s)
                  firstMass[base + s] += termScale * w.alpha.segment(std::int64_t(s) * Ks, Ks).sum();
              if (solvedMasses)
                for (int s = 0; s < S; ++s) {
                  double& m = (*solvedMasses)[base + s];
                  m = (r == 0 ? 0.0 : m) + termScale * w.alpha.segment(std::int64_t(s) * Ks, Ks).sum();
                }
              for (int s = 0; s < S && !pruneInLoop; ++s) {
                std::vector<CodeTerm>& out = rows[base + s];
                if (r == 0) out.clear();
                for (int j = 0; j < Ks; ++j) {
                  const double a = w.alpha[std::int64_t(s) * Ks + j];
                  if (!(a > 0)) continue;
                  CodeTerm term = cfg.terms[j];
                  term.weight = float(a * termScale);
                  out.push_back(term);
                }
              }
            }
          }
        }
        done += grp.count;
      }
      progress.advance(done);
      std::lock_guard<std::mutex> lock(mergeMutex);
      maxKkt = std::max(maxKkt, localKkt);
    });
    progress.throwIfCancelled("recover_sparse");
    for (const Workspace& w : work) {
      maxCondition = std::max(maxCondition, w.maxCondition);
      minUniformSeen = std::min(minUniformSeen, w.minUniformSeen);
    }
    judgeWindows = false;
  };

  if (solvedMasses) solvedMasses->assign(std::size_t(N) * C * S, 0.0);
  if (opt.muRule == MuRule::Auto) {
    firstMass.assign(std::size_t(N) * C * S, 0.0);
    runPass(false);
    // A first fit's mass is the pixel's transmittance estimate; only outliers — masses above
    // muScale times the 99th percentile of their channel (and slot) — are capped there, since
    // a cap that binds on ordinary pixels only shrinks them (measured: it costs dB under
    // Gaussian patterns, where the dictionary's cone alone regularises well).
    resolve.assign(std::size_t(N) * C * S, 0);
    for (int c = 0; c < C; ++c)
      for (int s = 0; s < S; ++s) {
        std::vector<double> masses;
        for (std::int64_t n = 0; n < N; ++n) {
          const double m = firstMass[(std::size_t(n) * C + c) * S + s];
          if (m > 0) masses.push_back(m);
        }
        if (masses.empty()) continue;
        auto q = masses.begin() + std::ptrdiff_t(0.99 * double(masses.size() - 1));
        std::nth_element(masses.begin(), q, masses.end());
        const double bound = opt.muScale * *q;
        for (std::int64_t n = 0; n < N; ++n) {
          const std::size_t i = (std::size_t(n) * C + c) * S + s;
          caps[i] = std::min(firstMass[i], bound);
          resolve[i] = firstMass[i] > bound;
        }
      }
  }
  runPass(opt.muRule != MuRule::Unbounded);
  if (!prunePass) progress.finish();
  progress.throwIfCancelled("recover_sparse");

  // Prune negligible weights, then flatten into the coded layout.
  std::vector<std::uint64_t> rowStart(rows.size() + 1, 0);
  std::vector<CodeTerm> terms;
  std::size_t total = 0;
  for (auto& r : rows) {
    if (pruneInLoop) {  // pruned rows hold no negligible weights
      total += r.size();
      continue;
    }
    float top = 0;
    for (const auto& t : r) top = std::max(top, t.weight);
    const float cut = float(opt.dropBelow) * top;
    r.erase(std::remove_if(r.begin(), r.end(), [&](const CodeTerm& t) { return t.weight <= cut; }), r.end());
    total += r.size();
  }
  terms.reserve(total);
  for (std::size_t i = 0; i < rows.size(); ++i) {
    terms.insert(terms.end(), rows[i].begin(), rows[i].end());
    rowStart[i + 1] = terms.size();
  }
  Ltm ltm = Ltm::fromCodes(outGeometry, C, atomSetOf(dict), std::move(rowStart), std::move(terms),
                           opt.coupled ? Coupling::Coupled : Coupling::PerChannel);

  Metadata& md = ltm.metadata();
  const char* method = opt.coupled ? "eq12-coupled" : (opt.shift == 0 ? "eq10-l1ball" : "eq11-shifted");
  md["method"] = std::string(method);
  md["shift"] = std::int64_t(opt.shift);
  md["shift_mode"] = std::string(centreOnly ? "centre" : shiftMode == ShiftMode::Average ? "average" : "joint");
  md["support_cells"] = std::int64_t(supportCells);
  md["resolved_frames"] = std::int64_t(resolved);
  const char* rule = opt.muRule == MuRule::Auto      ? "auto-first-fit-mass-capped-at-p99"
                     : opt.muRule == MuRule::Fixed   ? "fixed"
                     : opt.muRule == MuRule::PerPixel ? "per-pixel"
                                                      : "unbounded";
  md["mu_rule"] = std::string(rule);
  md["mu_scale"] = opt.muScale;
  if (opt.muRule == MuRule::Fixed) md["mu"] = opt.mu;
  md["patterns"] = std::int64_t(P);
  md["atoms"] = std::int64_t(dict.size());
  md["atom_window"] = std::int64_t(dict.window());
  md["underdetermined"] = std::int64_t(P <= g.nu());
  md["solves"] = solves.load();
  md["solver_failures"] = failures.load();
  md["fallbacks"] = fallbacks.load();
  if (useSet) {
    // Column generation's work (working_set.h): restricted solves and atoms that joined a set.
    std::int64_t restricted = 0, added = 0;
    for (const Workspace& w : work)
      for (const auto& set : w.sets) restricted += set.restrictedSolves(), added += set.atomsAdded();
    md["working_set_solves"] = restricted;
    md["working_set_atoms_added"] = added;
  }
  md["max_kkt_violation"] = maxKkt;
  md["pixels_missing_frames"] = missing.load();
  md["distinct_frames"] = std::int64_t(distinct.size());
  md["max_window_condition"] = maxCondition;
  md["ill_conditioned_windows"] = illConditioned.load();
  md["min_uniform_light_seen"] = minUniformSeen;
  md["uniform_light_unseen_windows"] = uniformUnseen.load();
  describeSaturation(ltm, Y, saturation, opt.saturation, saturated.load());
  md["mean_terms"] = double(ltm.terms().size()) / double(std::max<std::size_t>(1, rows.size()));
  auto it = dict.metadata().find("material");
  if (it != dict.metadata().end()) md["material"] = it->second;
  if (failures.load() > 0)
    addWarning(ltm, detail::concat(failures.load(), " solve(s) did not reach the KKT tolerance (results are "
                                   "feasible; see max_kkt_violation)"));
  if (missing.load() > 0)
    addWarning(ltm, detail::concat(missing.load(), " pixel-channel(s) had non-finite observations; those frames "
                                   "were skipped"));
  if (illConditioned.load() > 0)
    addWarning(ltm, detail::concat("ill-conditioned: ", illConditioned.load(), " of ", windowsJudged.load(),
                                   " window(s) have cond(L_n) above ", kIllConditionedCodes, " (largest ", maxCondition,
                                   "; 1e+30 = some lit direction never resolved) over their lit cells and ",
                                   distinct.size(), " distinct frame(s): the data pin down too few directions for ",
                                   "the codes there, and noise decides them. Use more (or less alike) frames."));
  if (uniformUnseen.load() > 0)
    addWarning(ltm, detail::concat("transmittance unresolved: in ", uniformUnseen.load(), " of ", windowsJudged.load(),
                                   " window(s) the frames resolve less than ", kUniformLightUnseen,
                                   " of uniform light (least ", minUniformSeen, "), which measures a pixel's "
                                   "transmittance: only the prior bounds the codes' mass there, and relighting by "
                                   "broad light (a floodlight, skies) is unreliable. Add frames with positive "
                                   "light (a floodlit frame), or give mu."));
  if (pruneInLoop) {
    CodePruningReport report;
    double rssSum = 0, bitsSum = 0;
    std::int64_t rssRows = 0, bitRows = 0;
    for (std::size_t i = 0; i < rowTermsBefore.size(); ++i) {
      report.termsBefore += rowTermsBefore[i];
      if (!std::isnan(rowRssIncrease[i])) rssSum += rowRssIncrease[i], ++rssRows;
      if (rowBits[i] >= 0) bitsSum += rowBits[i], ++bitRows;
    }
    const std::size_t rowCount = rows.size();
    report.termsAfter = std::int64_t(ltm.terms().size());
    report.meanTermsBefore = double(report.termsBefore) / double(std::max<std::size_t>(1, rowCount));
    report.meanTermsAfter = double(report.termsAfter) / double(std::max<std::size_t>(1, rowCount));
    report.meanRssIncrease = rssRows > 0 ? rssSum / double(rssRows) : 0.0;
    report.meanWeightBits = bitRows > 0 ? bitsSum / double(bitRows) : 0.0;
    report.resolvedDirections = pruneResolved;
    report.eliminated = pruneEliminate;
    detail::describePruning(md, report, pruning);
    md["prune"] = std::int64_t(1);
  } else if (opt.prune) {
    // Compact codes: backward elimination and refit on the same data, within the caps the
    // solves honoured (Auto: only the outlier rows were capped).
    CodePruningOptions po = opt.pruning;
    po.threads = opt.threads;
    po.saturation = saturation;  // the same frames left out
    po.rowCaps.assign(caps.size(), kInf);
    if (opt.muRule == MuRule::Fixed || opt.muRule == MuRule::PerPixel) po.rowCaps = caps;
    if (opt.muRule == MuRule::Auto)
      for (std::size_t i = 0; i < caps.size(); ++i)
        if (resolve[i]) po.rowCaps[i] = caps[i];
    if (opt.progress) {
      const double start = double(stages - 1) / stages;
      po.progress = [&](double f) { return opt.progress(start + f / stages); };
    }
    pruneCodes(ltm, Y, L, po);
    md["prune"] = std::int64_t(1);
    progress.finish();
    progress.throwIfCancelled("recover_sparse");
  } else {
    md["prune"] = std::int64_t(0);
  }
  return ltm;
}

}  // namespace vitrail
