// SPDX-License-Identifier: Apache-2.0
// Bindings of dictionary learning (Algorithm 1) and the Dictionary type.
#include <pybind11/eigen.h>

#include <cstring>

#include "common.h"
#include "vitrail/learning/dictionary.h"
#include "vitrail/learning/learn.h"
#include "vitrail/learning/training_set.h"
#include "vitrail/model/ltm.h"
#include "vitrail/solvers/homotopy.h"

namespace vitrail::python {

namespace {

py::list historyList(const std::vector<LearningRecord>& h) {
  py::list out;
  for (const LearningRecord& r : h) {
    py::dict d;
    d["epoch"] = r.epoch;
    d["samples"] = r.samples;
    d["objective"] = r.objective;
    d["updated"] = r.updated;
    d["l1"] = r.l1;
    d["nonzeros"] = r.nonZeros;
    d["snr_db"] = r.snrDb;
    d["lambda"] = r.lambda;
    d["reseeded"] = r.reseeded;
    d["seconds"] = r.seconds;
    out.append(d);
  }
  return out;
}

Connectivity toConnectivity(int c) {
  if (c == 4) return Connectivity::Four;
  if (c == 8) return Connectivity::Eight;
  throw py::value_error("connectivity must be 4 or 8, got " + std::to_string(c));
}

// `(n, w, w)` or `(n, ν)` signals with a known window: returns (pointer, n).
std::pair<const float*, std::int64_t> signalsOf(const FloatArray& a, int window, const char* what) {
  const py::ssize_t nu = py::ssize_t(window) * window;
  const bool ok = (a.ndim() == 3 && a.shape(1) == window && a.shape(2) == window) || (a.ndim() == 2 && a.shape(1) == nu);
  if (!ok)
    throw py::value_error(std::string(what) + ": expected shape (n, " + std::to_string(window) + ", " +
                          std::to_string(window) + ") or (n, " + std::to_string(nu) + "), got " + shapeOf(a));
  return {a.data(), std::int64_t(a.shape(0))};
}

// The LTMs of `ltms` (an Ltm or a sequence of them); the Python objects keep them alive.
std::vector<const Ltm*> ltmList(const py::handle& ltms, const char* what) {
  std::vector<const Ltm*> out;
  if (py::isinstance<Ltm>(ltms)) {
    out.push_back(&ltms.cast<const Ltm&>());
    return out;
  }
  if (!py::isinstance<py::sequence>(ltms) || py::isinstance<py::str>(ltms))
    throw py::type_error(std::string(what) + ": expected an Ltm or a list of Ltm");
  for (const py::handle& item : py::reinterpret_borrow<py::sequence>(ltms)) {
    if (!py::isinstance<Ltm>(item))
      throw py::type_error(std::string(what) + ": every item must be an Ltm, got " +
                           std::string(py::str(py::type::handle_of(item).attr("__name__"))));
    out.push_back(&item.cast<const Ltm&>());
  }
  if (out.empty()) throw py::value_error(std::string(what) + ": the list of LTMs is empty");
  return out;
}

TrainingSetOptions poolingOptions(int shift, double threshold, int connectivity, bool keepBorder,
                                  std::int64_t maxTraining, std::uint64_t seed, int threads) {
  TrainingSetOptions o;
  o.shift = shift;
  o.threshold = threshold;
  o.connectivity = toConnectivity(connectivity);
  o.keepBorder = keepBorder;
  o.maxSize = maxTraining;
  o.seed = seed;
  o.threads = threads;
  return o;
}

py::array_t<float> samplesArray(TrainingSet&& set) {
  const std::vector<py::ssize_t> shape{py::ssize_t(set.size()), set.window, set.window};
  return ownArray(std::move(set.samples), shape);
}

}  // namespace

void bindLearning(py::module_& m) {
  py::class_<Dictionary>(m, "Dictionary", R"doc(
A material dictionary D (Algorithm 1, eq. 8): K non-negative window x window atoms of unit mass.

An LTF tau is coded as tau = alpha D with alpha >= 0; because every atom sums to 1, ||alpha||_1 is the
pixel's total transmittance (the natural mu of eq. 10). `metadata` holds the provenance (material,
K, window, support, shift, training-set size, representation SNR and sparsity, iterations, library
version) and `history` the learner's convergence (one dict per epoch).)doc")
      .def_static("from_atoms", [](py::object atoms, const std::string& material) {
            FloatArray a = asFloatArray(atoms, "Dictionary.from_atoms: atoms");
            if (a.ndim() != 3 || a.shape(1) != a.shape(2) || a.shape(0) < 1)
              throw py::value_error("Dictionary.from_atoms: expected atoms of shape (K, w, w), got " + shapeOf(a));
            std::vector<float> data(a.data(), a.data() + a.size());
            Metadata md;
            md["material"] = material;
            return Dictionary::fromAtoms(int(a.shape(1)), std::move(data), std::move(md));
          },
          py::arg("atoms"), py::arg("material") = "",
          "Builds a dictionary from (K, w, w) non-negative atoms, normalising each to unit mass. Raises "
          "ValueError naming the atom if one is negative, non-finite or all zero.")
      .def_property_readonly("atoms", [](py::object self) {
            const Dictionary& d = self.cast<const Dictionary&>();
            py::array_t<float> a({py::ssize_t(d.size()), py::ssize_t(d.window()), py::ssize_t(d.window())},
                                 d.atoms().data(), self);
            py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
            return a;
          },
          "The atoms, (K, w, w) float32, each summing to 1; read-only (copy it to modify).")
      .def_property_readonly("window", &Dictionary::window)
      .def_property_readonly("nu", &Dictionary::nu, "Cells per atom, window**2.")
      .def_property_readonly("size", &Dictionary::size, "K, the number of atoms.")
      .def("__len__", &Dictionary::size)
      .def_property_readonly("metadata", [](const Dictionary& d) { return metadataDict(d.metadata()); })
      .def("set_metadata", [](Dictionary& d, const std::string& key, MetaValue v) { d.metadata()[key] = std::move(v); },
           py::arg("key"), py::arg("value"))
      .def_property_readonly("history", [](const Dictionary& d) { return historyList(d.history()); },
                             "Convergence: per epoch, objective (mean 1/2||b - alpha D||^2 before the "
                             "dictionary update), updated (after it, same codes), l1, nonzeros, snr_db, "
                             "lambda, reseeded, seconds.")
      .def("save", [](const Dictionary& d, const std::string& path) {
            py::gil_scoped_release release;
            saveDictionary(d, path);
          },
          py::arg("path"), "Writes the dictionary (lossless; see vitrail.load_dictionary).")
      .def("encode", [](const Dictionary& d, py::object signals, double epsilon, int maxNonZeros, double lambda,
                        bool refit, bool returnInfo, int threads) -> py::object {
            FloatArray a = asFloatArray(signals, "Dictionary.encode: signals");
            const auto [data, n] = signalsOf(a, d.window(), "Dictionary.encode: signals");
            CodingOptions o;
            o.epsilon = epsilon;
            o.maxNonZeros = maxNonZeros;
            o.lambda = lambda;
            o.refit = refit;
            o.threads = threads;
            CodingReport rep;
            std::vector<float> codes;
            {
              py::gil_scoped_release release;
              codes = encode(d, data, n, o, returnInfo ? &rep : nullptr);
            }
            py::array_t<float> out = ownArray(std::move(codes), {py::ssize_t(n), py::ssize_t(d.size())});
            if (!returnInfo) return std::move(out);
            py::dict info;
            info["lambda"] = py::array_t<double>(rep.lambda.size(), rep.lambda.data());
            info["residual"] = py::array_t<double>(rep.residual.size(), rep.residual.data());
            info["nonzeros"] = py::array_t<int>(rep.nonZeros.size(), rep.nonZeros.data());
            py::list stops;
            for (HomotopySolver::Stop s : rep.stop) stops.append(toString(s));
            info["stop"] = stops;
            return py::make_tuple(out, info);
          },
          py::arg("signals"), py::kw_only(), py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0,
          py::arg("lambda_") = 0.0, py::arg("refit") = false, py::arg("return_info") = false, py::arg("threads") = 0,
          R"doc(Sparse-codes signals (n, w, w) or (n, w*w): per signal, min ||alpha||_1 s.t.
||b - alpha D|| <= epsilon ||b||, alpha >= 0 (Algorithm 1's coder, a positive-Lasso homotopy run on the
atoms scaled to unit l2 norm), with at most max_nonzeros non-zeros (0 = no cap) and stopping at
lambda_ (0 = none); refit=True then refits the chosen support by non-negative least squares (undoing
the l1 shrinkage; codes are then no longer min-l1). Returns codes (n, K) float32 for the unit-mass atoms (signal ~ codes @ atoms), and
with return_info=True also a dict of per-signal arrays: lambda (of the unit-l2 problem), residual,
nonzeros, stop.)doc")
      .def("decode", [](const Dictionary& d, py::object codes) {
            FloatArray c = asFloatArray(codes, "Dictionary.decode: codes");
            if (c.ndim() != 2 || c.shape(1) != d.size())
              throw py::value_error("Dictionary.decode: expected codes of shape (n, " + std::to_string(d.size()) +
                                    "), got " + shapeOf(c));
            const std::int64_t n = c.shape(0);
            const int K = d.size(), nu = d.nu();
            std::vector<float> out(std::size_t(n) * nu, 0.f);
            {
              py::gil_scoped_release release;
              for (std::int64_t i = 0; i < n; ++i)
                for (int k = 0; k < K; ++k) {
                  const float a = c.data()[i * K + k];
                  if (a == 0.f) continue;
                  const float* atom = d.atom(k);
                  float* o = out.data() + std::size_t(i) * nu;
                  for (int j = 0; j < nu; ++j) o[j] += a * atom[j];
                }
            }
            return ownArray(std::move(out), {py::ssize_t(n), d.window(), d.window()});
          },
          py::arg("codes"), "tau = alpha D (eq. 8): codes (n, K) to LTFs (n, w, w).")
      .def("__eq__", [](const Dictionary& a, const Dictionary& b) { return a == b; })
      .def("__repr__", [](const Dictionary& d) {
        std::string material;
        auto it = d.metadata().find("material");
        if (it != d.metadata().end() && std::holds_alternative<std::string>(it->second))
          material = std::get<std::string>(it->second);
        return "Dictionary(atoms=" + std::to_string(d.size()) + ", window=" + std::to_string(d.window()) +
               (material.empty() ? "" : ", material='" + material + "'") + ")";
      });

  m.def("load_dictionary", [](const std::string& path) {
        py::gil_scoped_release release;
        return loadDictionary(path);
      },
      py::arg("path"),
      "Reads a dictionary written by Dictionary.save. Raises OSError if the file cannot be read and "
      "vitrail.FormatError (naming the path) if it is not a dictionary, truncated or corrupt.");
  m.def("save_dictionary", [](const Dictionary& d, const std::string& path) {
        py::gil_scoped_release release;
        saveDictionary(d, path);
      },
      py::arg("dictionary"), py::arg("path"), "Same as Dictionary.save.");

  m.def("training_set", [](py::object ltms, int shift, double threshold, int connectivity, bool keepBorder,
                           std::int64_t maxTraining, std::uint64_t seed, int threads) {
        const std::vector<const Ltm*> list = ltmList(ltms, "training_set: ltms");
        const TrainingSetOptions o = poolingOptions(shift, threshold, connectivity, keepBorder, maxTraining, seed, threads);
        TrainingSet set;
        {
          py::gil_scoped_release release;
          set = buildTrainingSet(list, o);
        }
        const int support = set.support;
        return py::make_tuple(samplesArray(std::move(set)), support);
      },
      py::arg("ltms"), py::arg("shift") = 1, py::arg("threshold") = 0.02, py::kw_only(), py::arg("connectivity") = 8,
      py::arg("keep_border") = false, py::arg("max_training") = 0, py::arg("seed") = 0, py::arg("threads") = 0,
      R"doc(The training container B of Algorithm 1 (Fig. 7). For every pixel and channel of the LTMs (an Ltm
or a list of them, sharing one window), the LTF's largest connected component (cells >= threshold x
its peak, `connectivity` 8 or 4; largest = most cells) is kept, near-empty LTFs and components cut by
the light plane's edge (unless keep_border) are skipped, and the component and all its translations
by up to `shift` cells that keep its mass in the window are pooled, each scaled to unit l2 norm;
max_training > 0 subsamples uniformly (seeded). Returns (samples (n, w, w) float32, support v), v
being the 99th percentile of the components' extents, in cells.)doc");

  m.def("learn_dictionary", [](py::object ltms, int atoms, int shift, const std::string& material, double threshold,
                               double epsilon, int maxNonZeros, int batchSize, int epochs, std::int64_t maxTraining,
                               std::uint64_t seed, py::object progress, double tolerance, int connectivity,
                               bool keepBorder, int threads) {
        // ltms: an Ltm, a list of Ltm, or an already pooled (n, w, w) training array.
        TrainingSet set;
        std::vector<const Ltm*> list;
        FloatArray samples;
        if (py::isinstance<py::array>(ltms)) {
          samples = asFloatArray(ltms, "learn_dictionary: training samples");
          if (samples.ndim() != 3 || samples.shape(1) != samples.shape(2))
            throw py::value_error("learn_dictionary: a training array must have shape (n, w, w), got " + shapeOf(samples));
        } else {
          list = ltmList(ltms, "learn_dictionary: ltms");
        }
        const TrainingSetOptions pool = poolingOptions(shift, threshold, connectivity, keepBorder, maxTraining, seed, threads);
        LearnOptions o;
        o.atoms = atoms;
        o.epsilon = epsilon;
        o.maxNonZeros = maxNonZeros;
        o.batchSize = batchSize;
        o.epochs = epochs;
        o.tolerance = tolerance;
        o.seed = seed;
        o.threads = threads;
        o.material = material;
        PyProgress cb(progress);
        o.progress = cb.get();
        return runWithProgress(cb, [&] {
          if (list.empty()) {
            set = trainingSetFromSamples(int(samples.shape(1)), samples.data(), samples.shape(0));
            if (maxTraining > 0) set = subsampleTrainingSet(set, maxTraining, seed);
          } else {
            set = buildTrainingSet(list, pool);
          }
          return learnDictionary(set, o);
        });
      },
      py::arg("ltms"), py::arg("atoms") = 256, py::arg("shift") = 1, py::kw_only(), py::arg("material") = "",
      py::arg("threshold") = 0.02, py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0,
      py::arg("batch_size") = 1024, py::arg("epochs") = 10, py::arg("max_training") = 500000, py::arg("seed") = 0,
      py::arg("progress") = py::none(), py::arg("tolerance") = 1e-2, py::arg("connectivity") = 8,
      py::arg("keep_border") = false, py::arg("threads") = 0,
      R"doc(Learns a material dictionary, Algorithm 1.

ltms is an Ltm, a list of Ltm (pooled as vitrail.training_set does, with shift, threshold,
connectivity, keep_border, seed) or an already pooled (n, w, w) training array (each sample scaled
to unit l2 norm). max_training (default 500000; 0 = all) subsamples the pooled set uniformly: online
learning gains nothing measurable beyond that (K = 1024 from 1.9M pooled vectors reached the same
representation SNR as from 300k), and it bounds memory and time. The learner alternates the l1 step, min ||alpha||_1 s.t.
||b - alpha D|| <= epsilon ||b||, alpha >= 0 (a positive-Lasso homotopy; max_nonzeros caps the
non-zeros), and the l2 step, min_D sum ||b - alpha D||^2 over non-negative atoms of norm <= 1
(block-coordinate descent on the sufficient statistics, Mairal et al. 2010), online in mini-batches
of batch_size (0 or >= n: full batch) for up to `epochs` epochs, stopping early once objective and
mean ||alpha||_1 change by less than `tolerance` (relative, between epochs). Atoms start as random
training samples (seeded); unused or duplicated atoms are re-seeded between epochs; the result's
atoms have unit mass.
progress(fraction) may return False to cancel (raises vitrail.Cancelled).)doc");

  m.def("lasso_homotopy", [](const Eigen::MatrixXd& D, const Eigen::VectorXd& b, double epsilon, int maxNonZeros,
                             double lambda) {
        if (D.cols() != b.size())
          throw py::value_error("lasso_homotopy: D must be (K, nu) with nu = len(b); got D " + std::to_string(D.rows()) +
                                "x" + std::to_string(D.cols()) + ", b " + std::to_string(b.size()));
        HomotopySolver s;
        Eigen::VectorXd x(D.rows());
        double kkt = 0;
        {
          py::gil_scoped_release release;
          s.setEpsilon(epsilon).setLambda(lambda).setMaxNonZeros(maxNonZeros);
          s.compute(D * D.transpose());
          const Eigen::VectorXd q = D * b;
          s.solve(q, b.squaredNorm(), x);
          kkt = s.kktViolation(q);
        }
        py::dict r;
        r["info"] = toString(s.info());
        r["stop"] = toString(s.stop());
        r["lambda"] = s.lambda();
        r["residual"] = s.residual();
        r["steps"] = s.steps();
        r["skipped"] = s.skipped();
        r["kkt_violation"] = kkt;
        return py::make_tuple(x, r);
      },
      py::arg("D"), py::arg("b"), py::kw_only(), py::arg("epsilon") = 0.0, py::arg("max_nonzeros") = 0,
      py::arg("lambda_") = 0.0,
      R"doc(The coder of Algorithm 1 on its own: follows the positive-Lasso path of
min_{alpha >= 0} 1/2 ||b - alpha D||^2 + lambda ||alpha||_1 (D is (K, nu), atoms as rows) from alpha = 0
and stops when ||b - alpha D|| <= epsilon (absolute; 0 = off), when lambda reaches lambda_, or before
exceeding max_nonzeros. Returns (alpha, report); report['lambda'] is the lambda the solution is exact for.)doc");
}

}  // namespace vitrail::python
