// SPDX-License-Identifier: Apache-2.0
// Bindings of tiers/tiers.h: the model tiers (fit_*), choose_tiers and its TierReport,
// build_candidate and assemble_tiers.
#include "../common.h"
#include "vitrail/learning/dictionary.h"
#include "vitrail/tiers/tiers.h"

namespace vitrail::python {

namespace {

// The tier bindings have always refit coded rows by default, where CodingOptions does not
// (Dictionary.encode keeps refit off, as CodingOptions).
constexpr bool kTierRefit = true;

CodingOptions codingArgs(double epsilon, int maxNonZeros, bool refit, int threads) {
  CodingOptions c;
  c.epsilon = epsilon;
  c.maxNonZeros = maxNonZeros;
  c.refit = refit;
  c.threads = threads;
  return c;
}

// The options every tier binding shares (choose_tiers adds its tolerance, tiles and windows).
TierOptions tierOptions(int phaseBins, double epsilon, int maxNonZeros, bool refit, int threads) {
  TierOptions o;
  o.homogeneous.phaseBins = phaseBins;
  o.coding = codingArgs(epsilon, maxNonZeros, refit, threads);
  o.threads = threads;
  return o;
}

py::dict candidateDict(const TierCandidate& c) {
  py::dict d;
  d["tier"] = tierName(c.tier);
  d["window"] = c.window;
  d["bytes"] = c.bytes;
  d["snr_db"] = c.snrDb;
  d["label"] = c.label();
  return d;
}

}  // namespace

void bindTiersTiers(py::module_& m) {
  m.def("fit_transmittance", [](const Ltm& t, int threads) { py::gil_scoped_release r; return fitTransmittance(t, threads); },
        py::arg("ltm"), py::arg("threads") = 0,
        "Transmittance tier (Fig. 4a, nu = 1): each row's mass on the cell nearest its centroid. Banded w=1 when "
        "every such cell is the anchor, else coded against a 1x1 delta atom with shifts.");
  m.def("fit_homogeneous", [](const Ltm& t, int phaseBins, int iterations, int threads) {
        HomogeneousOptions o;
        o.phaseBins = phaseBins;
        o.iterations = iterations;
        o.threads = threads;
        py::gil_scoped_release r;
        return fitHomogeneous(t, o);
      },
      py::arg("ltm"), py::kw_only(), py::arg("phase_bins") = HomogeneousOptions{}.phaseBins,
      py::arg("iterations") = HomogeneousOptions{}.iterations, py::arg("threads") = HomogeneousOptions{}.threads,
      "Homogeneous tier (Fig. 4b): one shared PSF (one atom per sub-pixel phase of the camera-to-light map) x "
      "per-pixel transmittance, a coded LTM with one term a row.");
  m.def("fit_homogeneous_from_data", [](py::object Y, py::object L, const BandGeometry& g, int phaseBins,
                                        int iterations, int threads) {
        FloatArray ya = asFloatArray(Y, "fit_homogeneous_from_data: Y");
        FloatArray la = asFloatArray(L, "fit_homogeneous_from_data: L");
        ConstStackView yv = stackView(ya, "fit_homogeneous_from_data: Y"), lv = stackView(la, "fit_homogeneous_from_data: L");
        HomogeneousOptions o;
        o.phaseBins = phaseBins;
        o.iterations = iterations;
        o.threads = threads;
        py::gil_scoped_release r;
        return fitHomogeneousFromData(yv, lv, g, o);
      },
      // iterations: this binding's own default, 8, not HomogeneousOptions' 4 (fit_homogeneous's).
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("phase_bins") = HomogeneousOptions{}.phaseBins,
      py::arg("iterations") = 8, py::arg("threads") = HomogeneousOptions{}.threads,
      "Homogeneous tier straight from observations Y (P, H_c, W_c, C) under L (P, H_l, W_l, C or 1): "
      "alternating NNLS (t per row in closed form, each phase's PSF by exact NNLS). Needs far fewer "
      "patterns than eq. (7): nu unknowns per phase plus one per row.");
  m.def("fit_banded", [](const Ltm& t, int window, int threads) { py::gil_scoped_release r; return fitBanded(t, window, threads); },
        py::arg("ltm"), py::arg("window"), py::arg("threads") = 0,
        "Banded tier: each row's central window x window cells, rescaled to keep its mass.");
  m.def("fit_coded", [](const Ltm& t, const Dictionary& d, double epsilon, int maxNonZeros, bool refit, int threads) {
        const CodingOptions c = codingArgs(epsilon, maxNonZeros, refit, threads);
        py::gil_scoped_release r;
        return fitCoded(t, d, c);
      },
      py::arg("ltm"), py::arg("dictionary"), py::kw_only(), py::arg("epsilon") = CodingOptions{}.epsilon,
      py::arg("max_nonzeros") = CodingOptions{}.maxNonZeros, py::arg("refit") = kTierRefit,
      py::arg("threads") = CodingOptions{}.threads,
      "Coded tier (Fig. 4c) of a banded LTM: every row sparse-coded in the dictionary (same window).");

  py::class_<TierReport>(m, "TierReport", "Outcome of choose_tiers: candidates, and the tier chosen per tile.")
      .def_property_readonly("candidates", [](const TierReport& r) {
        py::list l;
        for (const auto& c : r.candidates) l.append(candidateDict(c));
        return l;
      }, "One dict per candidate: tier, window, bytes (whole model), snr_db (whole LTM), label.")
      .def_readonly("tiles_x", &TierReport::tilesX)
      .def_readonly("tiles_y", &TierReport::tilesY)
      .def_readonly("tile_size", &TierReport::tileSize)
      .def_readonly("min_snr_db", &TierReport::minSnrDb)
      .def_readonly("reference_bytes", &TierReport::referenceBytes)
      .def_readonly("chosen_bytes", &TierReport::chosenBytes)
      .def("chosen", [](const TierReport& r) {
        py::array_t<std::int32_t> a({r.tilesY, r.tilesX});
        for (std::size_t i = 0; i < r.tiles.size(); ++i) a.mutable_data()[i] = r.tiles[i].chosen;
        return a;
      }, "Index into candidates of each tile's choice, (tiles_y, tiles_x).")
      .def("tile_snr_db", [](const TierReport& r) {
        const py::ssize_t n = py::ssize_t(r.candidates.size());
        py::array_t<double> a({py::ssize_t(r.tilesY), py::ssize_t(r.tilesX), n});
        for (std::size_t i = 0; i < r.tiles.size(); ++i)
          for (py::ssize_t k = 0; k < n; ++k) a.mutable_data()[i * n + k] = r.tiles[i].snrDb[std::size_t(k)];
        return a;
      }, "Relit SNR (dB) of every candidate on every tile, (tiles_y, tiles_x, candidates).")
      .def("tile_bytes", [](const TierReport& r) {
        const py::ssize_t n = py::ssize_t(r.candidates.size());
        py::array_t<std::int64_t> a({py::ssize_t(r.tilesY), py::ssize_t(r.tilesX), n});
        for (std::size_t i = 0; i < r.tiles.size(); ++i)
          for (py::ssize_t k = 0; k < n; ++k) a.mutable_data()[i * n + k] = std::int64_t(r.tiles[i].bytes[std::size_t(k)]);
        return a;
      }, "Bytes of every candidate's rows on every tile, (tiles_y, tiles_x, candidates).")
      .def("tiers", [](const TierReport& r) {
        py::list l;
        for (const auto& t : r.tiles) l.append(tierName(r.candidates[std::size_t(t.chosen)].tier));
        return l;
      }, "Tier name of each tile, row-major.")
      .def("tier_at", [](const TierReport& r, int x, int y) { return std::string(tierName(r.tierAt(x, y))); },
           py::arg("x"), py::arg("y"))
      .def("counts", [](const TierReport& r) {
        py::dict d;
        const auto n = r.counts();
        for (Tier t : {Tier::Transmittance, Tier::Homogeneous, Tier::Banded, Tier::Coded})
          d[tierName(t)] = n[std::size_t(t)];
        return d;
      }, "Tiles per tier.")
      .def("describe", &TierReport::describe)
      .def("__repr__", &TierReport::describe);

  m.def("choose_tiers", [](const Ltm& ref, py::object heldOut, double minSnrDb, int tileSize, std::vector<int> windows,
                           const Dictionary* dict, int phaseBins, double epsilon, int maxNonZeros, bool refit,
                           int threads, py::object progress) {
        FloatArray a = asFloatArray(heldOut, "choose_tiers: held_out");
        ConstStackView v = stackView(a, "choose_tiers: held_out");
        TierOptions o = tierOptions(phaseBins, epsilon, maxNonZeros, refit, threads);
        o.minSnrDb = minSnrDb;
        o.tileSize = tileSize;
        o.bandWindows = std::move(windows);
        PyProgress cb(progress);
        o.progress = cb.get();
        return runWithProgress(cb, [&] { return chooseTiers(ref, v, o, dict); });
      },
      py::arg("reference"), py::arg("held_out"), py::kw_only(), py::arg("min_snr_db") = TierOptions{}.minSnrDb,
      py::arg("tile_size") = TierOptions{}.tileSize, py::arg("band_windows") = TierOptions{}.bandWindows,
      py::arg("dictionary") = nullptr, py::arg("phase_bins") = TierOptions{}.homogeneous.phaseBins,
      py::arg("epsilon") = TierOptions{}.coding.epsilon, py::arg("max_nonzeros") = TierOptions{}.coding.maxNonZeros,
      py::arg("refit") = kTierRefit, py::arg("threads") = TierOptions{}.threads, py::arg("progress") = py::none(),
      "Chooses per tile the cheapest model tier whose relit SNR against the reference, under the held-out "
      "illuminations (P, H_l, W_l, C or 1), is at least min_snr_db. Returns a TierReport.");
  m.def("build_candidate", [](const Ltm& ref, const std::string& tier, int window, const Dictionary* dict,
                              int phaseBins, double epsilon, int maxNonZeros, bool refit, int threads) {
        TierCandidate c;
        c.tier = tierFromName(tier);
        c.window = window > 0 ? window : ref.geometry().window();
        const TierOptions o = tierOptions(phaseBins, epsilon, maxNonZeros, refit, threads);
        py::gil_scoped_release r;
        return buildCandidate(ref, c, o, dict);
      },
      py::arg("reference"), py::arg("tier"), py::kw_only(), py::arg("window") = 0, py::arg("dictionary") = nullptr,
      py::arg("phase_bins") = TierOptions{}.homogeneous.phaseBins, py::arg("epsilon") = TierOptions{}.coding.epsilon,
      py::arg("max_nonzeros") = TierOptions{}.coding.maxNonZeros, py::arg("refit") = kTierRefit,
      py::arg("threads") = TierOptions{}.threads, "The model of one tier for the whole LTM (as choose_tiers builds it).");
  m.def("assemble_tiers", [](const Ltm& ref, const TierReport& report, const Dictionary* dict, int phaseBins,
                             double epsilon, int maxNonZeros, bool refit, int threads) {
        const TierOptions o = tierOptions(phaseBins, epsilon, maxNonZeros, refit, threads);
        py::gil_scoped_release r;
        return assembleTiers(ref, report, o, dict);
      },
      py::arg("reference"), py::arg("report"), py::kw_only(), py::arg("dictionary") = nullptr,
      py::arg("phase_bins") = TierOptions{}.homogeneous.phaseBins, py::arg("epsilon") = TierOptions{}.coding.epsilon,
      py::arg("max_nonzeros") = TierOptions{}.coding.maxNonZeros, py::arg("refit") = kTierRefit,
      py::arg("threads") = TierOptions{}.threads,
      "One coded Ltm holding each tile's chosen tier model (pass choose_tiers' dictionary and options): each "
      "tile relights as its model does; metadata tier_map has one letter a tile (t, h, b, c).");
}

}  // namespace vitrail::python
