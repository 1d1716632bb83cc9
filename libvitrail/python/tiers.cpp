// SPDX-License-Identifier: Apache-2.0
// Bindings of the fast relighting paths (PreparedRelighter), model tiers and the LOD pyramid.
#include <limits>

#include "common.h"
#include "vitrail/learning/dictionary.h"
#include "vitrail/model/lod.h"
#include "vitrail/model/tiers.h"
#include "vitrail/relight/prepared.h"

namespace vitrail::python {

namespace {

RelightPrecision precisionFromName(const std::string& name) {
  try {
    return relightPrecisionFromName(name);
  } catch (const InvalidArgument& e) {
    throw py::value_error(e.what());
  }
}

PreparedRelightOptions preparedOptions(const std::string& path, const std::string& precision, double tol,
                                       int lightChannels, int threads) {
  PreparedRelightOptions o;
  o.path = relightPathFromName(path);
  o.precision = precisionFromName(precision);
  o.basisTolerance = tol;
  o.lightChannels = lightChannels;
  o.threads = threads;
  return o;
}

const std::string kDefaultPrecision = relightPrecisionName(PreparedRelightOptions{}.precision);

py::dict costsDict(const RelightCosts& c) {
  py::dict d;
  d["codes"] = c.codes;
  d["band"] = c.band;
  d["planes"] = c.planes;
  d["basis"] = c.basis;
  return d;
}

void bindPrepared(py::module_& m) {
  py::class_<PreparedRelighter>(m, "PreparedRelighter", R"doc(
An LTM converted once for fast repeated relighting, y = T l.

path: "auto" (cost model), "codes" (as stored), "band" (decoded band), "planes" (coded LTMs:
per-atom pre-filtered light planes, one GEMM a frame) or "basis" (lossy: rows on the r leading
principal directions, r the smallest rank within basis_tolerance = ||T - T^||_F / ||T||_F).
precision: "float16" (the default: band weights / basis coefficients to half precision, relative error
<= 2^-11 of |T| l), "float32" (exact) or "int8" (band weights on a
per-row 8-bit grid, |w^ - w| <= (max(0, max w) - min(0, min w)) / 510). light_channels: what the
cost model plans for (1 = grey light, 0 = the LTM's channels). relight() calls on one object are
serialised; use one object per thread for concurrency.)doc")
      .def(py::init([](const Ltm& t, const std::string& path, const std::string& precision, double tol,
                       int lightChannels, int threads) {
             const PreparedRelightOptions o = preparedOptions(path, precision, tol, lightChannels, threads);
             py::gil_scoped_release release;
             return PreparedRelighter(t, o);
           }),
           py::arg("ltm"), py::kw_only(), py::arg("path") = "auto", py::arg("precision") = kDefaultPrecision,
           py::arg("basis_tolerance") = 0.0, py::arg("light_channels") = 0, py::arg("threads") = 0)
      .def("relight", [](const PreparedRelighter& r, py::object light, py::object out) {
            FloatArray a = asFloatArray(light, "PreparedRelighter.relight: light");
            ConstImageView v = imageView(a, "PreparedRelighter.relight: light");
            if (!out.is_none()) {
              auto o = py::array_t<float, py::array::c_style>::ensure(out);
              if (!o || o.ndim() != 3 || !o.writeable() || !py::isinstance<py::array_t<float>>(out) ||
                  !(py::reinterpret_borrow<py::array>(out).flags() & py::array::c_style))
                throw py::value_error("PreparedRelighter.relight: out must be a writeable C-contiguous float32 array (H_c, W_c, C)");
              ImageView ov{o.mutable_data(), int(o.shape(0)), int(o.shape(1)), int(o.shape(2))};
              {
                py::gil_scoped_release release;
                r.relight(v, ov);
              }
              return out;
            }
            Image img;
            {
              py::gil_scoped_release release;
              img = r.relight(v);
            }
            return py::object(toArray(std::move(img)));
          },
          py::arg("light"), py::arg("out") = py::none(),
          "y = T l for a light (H_l, W_l, C) or (H_l, W_l, 1); writes into `out` when given (no allocation).")
      .def_property_readonly("path", [](const PreparedRelighter& r) { return std::string(relightPathName(r.path())); })
      .def_property_readonly("precision", [](const PreparedRelighter& r) {
        return std::string(relightPrecisionName(r.precision()));
      })
      .def_property_readonly("nbytes", &PreparedRelighter::bytes, "Bytes of the prepared layout.")
      .def_property_readonly("costs", [](const PreparedRelighter& r) { return costsDict(r.costs()); },
                             "Cost-model estimates, seconds per frame, for each path (inf where it does not apply).")
      .def_property_readonly("basis_rank", &PreparedRelighter::basisRank)
      .def_property_readonly("basis_error", &PreparedRelighter::basisError,
                             "Estimated ||T - T^||_F / ||T||_F of the basis path (0 for exact paths).")
      .def_property_readonly("geometry", &PreparedRelighter::geometry)
      .def_property_readonly("channels", &PreparedRelighter::channels)
      .def("__repr__", &PreparedRelighter::describe);
}

Tier tierFromName(const std::string& name) {
  for (Tier t : {Tier::Transmittance, Tier::Homogeneous, Tier::Banded, Tier::Coded})
    if (name == tierName(t)) return t;
  throw py::value_error("tier must be transmittance, homogeneous, banded or coded; got '" + name + "'");
}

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

void bindTierChooser(py::module_& m) {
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
      py::arg("ltm"), py::kw_only(), py::arg("phase_bins") = 4, py::arg("iterations") = 4, py::arg("threads") = 0,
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
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("phase_bins") = 4,
      py::arg("iterations") = 8, py::arg("threads") = 0,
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
      py::arg("ltm"), py::arg("dictionary"), py::kw_only(), py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0,
      py::arg("refit") = true, py::arg("threads") = 0,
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
      py::arg("reference"), py::arg("held_out"), py::kw_only(), py::arg("min_snr_db") = 30.0, py::arg("tile_size") = 32,
      py::arg("band_windows") = std::vector<int>{}, py::arg("dictionary") = nullptr, py::arg("phase_bins") = 4,
      py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0, py::arg("refit") = true, py::arg("threads") = 0,
      py::arg("progress") = py::none(),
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
      py::arg("phase_bins") = 4, py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0, py::arg("refit") = true,
      py::arg("threads") = 0, "The model of one tier for the whole LTM (as choose_tiers builds it).");
  m.def("assemble_tiers", [](const Ltm& ref, const TierReport& report, const Dictionary* dict, int phaseBins,
                             double epsilon, int maxNonZeros, bool refit, int threads) {
        const TierOptions o = tierOptions(phaseBins, epsilon, maxNonZeros, refit, threads);
        py::gil_scoped_release r;
        return assembleTiers(ref, report, o, dict);
      },
      py::arg("reference"), py::arg("report"), py::kw_only(), py::arg("dictionary") = nullptr,
      py::arg("phase_bins") = 4, py::arg("epsilon") = 0.05, py::arg("max_nonzeros") = 0, py::arg("refit") = true,
      py::arg("threads") = 0,
      "One coded Ltm holding each tile's chosen tier model (pass choose_tiers' dictionary and options): each "
      "tile relights as its model does; metadata tier_map has one letter a tile (t, h, b, c).");
}

void bindLod(py::module_& m) {
  m.def("coarsen", [](const Ltm& t, int threads) { py::gil_scoped_release r; return coarsen(t, threads); },
        py::arg("ltm"), py::arg("threads") = 0,
        "One LOD level coarser: 2x2 camera means, 2x2 light blocks summed (mass kept); banded.");
  m.def("pool_light", [](py::object light, int level) {
        FloatArray a = asFloatArray(light, "pool_light: light");
        ConstImageView v = imageView(a, "pool_light: light");
        Image out;
        {
          py::gil_scoped_release r;
          out = poolLight(v, level);
        }
        return toArray(std::move(out));
      },
      py::arg("light"), py::arg("level"), "The light for LOD level `level`: level times 2x2 block means.");
  m.def("choose_level", [](double footprint, int levels, std::optional<int> override, double bias) {
        return chooseLevel(footprint, levels, override ? *override : -1, bias);
      },
      py::arg("footprint"), py::arg("levels"), py::arg("override") = py::none(), py::arg("bias") = 0.0,
      "LOD level for a window whose footprint is `footprint` screen pixels per LTM camera pixel (one axis): "
      "floor(log2(1/footprint) + bias) clamped to [0, levels-1]; `override` picks a level instead.");

  py::class_<LodPyramid>(m, "LodPyramid", "Levels 0 (the LTM) to L-1 of an LTM, each pooled 2x2 from the one below.")
      .def_property_readonly("levels", &LodPyramid::levels)
      .def("__len__", &LodPyramid::levels)
      .def("level", &LodPyramid::level, py::arg("k"), py::return_value_policy::reference_internal)
      .def("__getitem__", [](const LodPyramid& p, int k) -> const Ltm& {
        if (k < 0) k += p.levels();
        if (k < 0 || k >= p.levels()) throw py::index_error("LodPyramid: level out of range");
        return p.level(k);
      }, py::return_value_policy::reference_internal)
      .def("choose_level", [](const LodPyramid& p, double footprint, std::optional<int> override, double bias) {
        return p.chooseLevel(footprint, override ? *override : -1, bias);
      }, py::arg("footprint"), py::arg("override") = py::none(), py::arg("bias") = 0.0)
      .def("relight", [](const LodPyramid& p, py::object light, int k, int threads) {
        FloatArray a = asFloatArray(light, "LodPyramid.relight: light");
        ConstImageView v = imageView(a, "LodPyramid.relight: light");
        Image out;
        {
          py::gil_scoped_release r;
          out = p.relight(v, k, threads);
        }
        return toArray(std::move(out));
      }, py::arg("light"), py::arg("level"), py::arg("threads") = 0,
         "Relights level k; the light is at level 0's size (pooled here) or at level k's.")
      .def_property_readonly("nbytes", &LodPyramid::bytes)
      .def("__repr__", [](const LodPyramid& p) {
        std::string s = "LodPyramid(" + std::to_string(p.levels()) + " levels:";
        for (int k = 0; k < p.levels(); ++k) {
          const auto& g = p.level(k).geometry();
          s += " " + std::to_string(g.camera().width) + "x" + std::to_string(g.camera().height) + "/w" +
               std::to_string(g.window());
        }
        return s + ")";
      });
  m.def("lod_pyramid", [](const Ltm& t, int levels, int threads, py::object progress) {
        LodOptions o;
        o.levels = levels;
        o.threads = threads;
        PyProgress cb(progress);
        o.progress = cb.get();
        return runWithProgress(cb, [&] { return LodPyramid::build(t, o); });
      },
      py::arg("ltm"), py::arg("levels") = 0, py::arg("threads") = 0, py::arg("progress") = py::none(),
      "Builds the LOD pyramid of an LTM (levels = 0: until the camera's shorter side is below 16 px or the "
      "light's below 4).");

  // Ltm methods (the class is bound by bindModel).
  auto ltm = py::reinterpret_borrow<py::class_<Ltm>>(m.attr("Ltm"));
  ltm.def("coarsen", [](const Ltm& t, int threads) { py::gil_scoped_release r; return coarsen(t, threads); },
          py::arg("threads") = 0, "One LOD level coarser (see vitrail.coarsen).");
  ltm.def("level", [](const Ltm& t, int k, int threads) {
        if (k < 0) throw py::value_error("Ltm.level: level must be >= 0, got " + std::to_string(k));
        py::gil_scoped_release r;
        Ltm cur = t;
        for (int i = 0; i < k; ++i) cur = coarsen(cur, threads);
        return cur;
      },
      py::arg("k"), py::arg("threads") = 0, "LOD level k of this LTM (k 2x2 poolings; level 0 is a copy).");
  ltm.def("prepare", [](const Ltm& t, const std::string& path, const std::string& precision, double tol,
                        int lightChannels, int threads) {
        const PreparedRelightOptions o = preparedOptions(path, precision, tol, lightChannels, threads);
        py::gil_scoped_release release;
        return PreparedRelighter(t, o);
      },
      py::kw_only(), py::arg("path") = "auto", py::arg("precision") = kDefaultPrecision, py::arg("basis_tolerance") = 0.0,
      py::arg("light_channels") = 0, py::arg("threads") = 0, "A PreparedRelighter for fast repeated relighting.");
}

}  // namespace

void bindTiers(py::module_& m) {
  bindPrepared(m);
  bindTierChooser(m);
  bindLod(m);
}

}  // namespace vitrail::python
