// SPDX-License-Identifier: Apache-2.0
// Bindings of the simulation part (procedural glass, illumination ensembles, noise). The
// friendly front end with defaults and docs is the pure-Python module `vitrail.simulate`.
#include <cstring>
#include <utility>

#include "common.h"
#include "vitrail/simulate/glass.h"
#include "vitrail/simulate/noise.h"
#include "vitrail/simulate/patterns.h"

namespace vitrail::python {

namespace {

// The numeric fields of the parameter structs, by Python name: one table drives the
// read-write attributes, the keyword constructors and `replace`.
template <class T>
using DoubleFields = std::vector<std::pair<const char*, double T::*>>;

const DoubleFields<GlassMaterial>& materialFields() {
  static const DoubleFields<GlassMaterial> f = {
      {"sigma", &GlassMaterial::sigma},
      {"sigma_spread", &GlassMaterial::sigmaSpread},
      {"anisotropy", &GlassMaterial::anisotropy},
      {"support_radius", &GlassMaterial::supportRadius},
      {"feature_scale", &GlassMaterial::featureScale},
      {"transmittance_variation", &GlassMaterial::transmittanceVariation},
      {"bubble_density", &GlassMaterial::bubbleDensity},
      {"bubble_radius", &GlassMaterial::bubbleRadius},
      {"bubble_displacement", &GlassMaterial::bubbleDisplacement},
      {"bubble_lobe_weight", &GlassMaterial::bubbleLobeWeight},
      {"corrosion_coverage", &GlassMaterial::corrosionCoverage},
      {"corrosion_strength", &GlassMaterial::corrosionStrength},
      {"shift_amplitude", &GlassMaterial::shiftAmplitude},
  };
  return f;
}

const DoubleFields<GlassLayout>& layoutFields() {
  static const DoubleFields<GlassLayout> f = {
      {"pane_size", &GlassLayout::paneSize},
      {"lead_width", &GlassLayout::leadWidth},
      {"paint_fraction", &GlassLayout::paintFraction},
      {"paint_transmittance", &GlassLayout::paintTransmittance},
      {"paint_scatter", &GlassLayout::paintScatter},
  };
  return f;
}

void applyMaterial(GlassMaterial& m, const py::kwargs& kw) {
  for (auto item : kw) {
    const std::string key = py::str(item.first);
    bool found = false;
    for (const auto& [name, ptr] : materialFields())
      if (key == name) {
        m.*ptr = item.second.cast<double>();
        found = true;
      }
    if (!found) throw py::type_error("GlassMaterial: unknown field '" + key + "'");
  }
}

void applyLayout(GlassLayout& l, const py::kwargs& kw) {
  for (auto item : kw) {
    const std::string key = py::str(item.first);
    if (key == "palette") {
      l.palette = item.second.cast<std::vector<std::array<double, 3>>>();
      continue;
    }
    if (key == "seed") {
      l.seed = item.second.cast<std::uint64_t>();
      continue;
    }
    bool found = false;
    for (const auto& [name, ptr] : layoutFields())
      if (key == name) {
        l.*ptr = item.second.cast<double>();
        found = true;
      }
    if (!found) throw py::type_error("GlassLayout: unknown field '" + key + "'");
  }
}

template <class T>
py::dict fieldsDict(const T& v, const DoubleFields<T>& fields) {
  py::dict d;
  for (const auto& [name, ptr] : fields) d[name] = v.*ptr;
  return d;
}

py::array_t<float> imageArray(const Image& img, bool squeeze) {
  std::vector<float> data(img.pixels());
  std::vector<py::ssize_t> shape{img.height(), img.width()};
  if (!squeeze) shape.push_back(img.channels());
  return ownArray(std::move(data), shape);
}

py::array_t<std::uint8_t> labelArray(const Image& labels) {
  py::array_t<std::uint8_t> a({py::ssize_t(labels.height()), py::ssize_t(labels.width())});
  auto* dst = a.mutable_data();
  const float* src = labels.data();
  for (std::size_t i = 0, n = std::size_t(labels.height()) * labels.width(); i < n; ++i)
    dst[i] = std::uint8_t(src[i]);
  return a;
}

}  // namespace

void bindSimulate(py::module_& m) {
  auto mat = py::class_<GlassMaterial>(m, "GlassMaterial", R"doc(
The PSF family of one glass type (a distribution: the slab's seed realises it). Lengths in light pixels.

GlassMaterial(**fields) starts from the heterogeneous preset and sets the given fields; the presets
are GlassMaterial.heterogeneous(), .homogeneous() (one PSF everywhere: Toeplitz, Fig. 3c) and
.clear() (delta PSF, transparent coloured glass, Fig. 3a). See vitrail.simulate for the fields.)doc");
  mat.def(py::init([](py::kwargs kw) {
        GlassMaterial v;
        applyMaterial(v, kw);
        return v;
      }))
      .def_static("heterogeneous", &GlassMaterial::heterogeneous,
                  "Realistic heterogeneous glass: varying sigma ~0.8, bubbles, corrosion, surface shifts.")
      .def_static("homogeneous", &GlassMaterial::homogeneous,
                  "One shared PSF everywhere (no spread, anisotropy, bubbles, corrosion or shifts).")
      .def_static("clear", &GlassMaterial::clear, "Transparent coloured glass: delta PSF.")
      .def("replace", [](const GlassMaterial& v, py::kwargs kw) {
            GlassMaterial c = v;
            applyMaterial(c, kw);
            return c;
          }, "A copy with the given fields changed.")
      .def("to_dict", [](const GlassMaterial& v) { return fieldsDict(v, materialFields()); })
      .def("__repr__", &GlassMaterial::describe)
      .def(py::pickle([](const GlassMaterial& v) { return fieldsDict(v, materialFields()); },
                      [](py::dict d) {
                        GlassMaterial v;
                        applyMaterial(v, py::kwargs(d));
                        return v;
                      }));
  for (const auto& [name, ptr] : materialFields()) mat.def_readwrite(name, ptr);

  auto lay = py::class_<GlassLayout>(m, "GlassLayout", R"doc(
The window's design: jittered-Voronoi panes of about pane_size camera px joined by opaque lead came
of lead_width px, grisaille strokes covering paint_fraction of the glass (transmittance x
paint_transmittance, extra PSF sigma paint_scatter light px), a palette of RGB pane transmittances
in (0, 1], and the seed that drives every random choice of the slab.)doc");
  lay.def(py::init([](py::kwargs kw) {
        GlassLayout v;
        applyLayout(v, kw);
        return v;
      }))
      .def_readwrite("palette", &GlassLayout::palette, "List of (r, g, b) transmittances in (0, 1].")
      .def_readwrite("seed", &GlassLayout::seed)
      .def_static("default_palette", &GlassLayout::defaultPalette)
      .def("replace", [](const GlassLayout& v, py::kwargs kw) {
            GlassLayout c = v;
            applyLayout(c, kw);
            return c;
          }, "A copy with the given fields changed.")
      .def("__repr__", &GlassLayout::describe);
  for (const auto& [name, ptr] : layoutFields()) lay.def_readwrite(name, ptr);

  m.def("simulate_glass", [](const BandGeometry& g, int channels, const GlassMaterial& material,
                             const GlassLayout& layout, int threads) {
        SimulatedGlass s;
        {
          py::gil_scoped_release release;
          s = simulateGlass(g, channels, material, layout, threads);
        }
        return py::make_tuple(std::move(s.ltm), labelArray(s.labels), imageArray(s.shifts, false),
                              imageArray(s.transmittance, false));
      },
      py::arg("geometry"), py::arg("channels"), py::arg("material"), py::arg("layout"), py::arg("threads") = 0,
      "Procedural slab: returns (ltm, labels (H, W) uint8, shifts (H, W, 2), transmittance (H, W, C)).");

  py::enum_<PatternKind>(m, "PatternKind")
      .value("GAUSSIAN", PatternKind::Gaussian)
      .value("UNIFORM", PatternKind::Uniform)
      .value("BERNOULLI", PatternKind::Bernoulli)
      .value("HADAMARD", PatternKind::Hadamard);

  m.def("hadamard_order", &hadamardOrder, py::arg("light_pixels"),
        "Order of the Hadamard patterns for M light pixels: the next power of two >= M.");

  m.def("make_patterns", [](PatternKind kind, int count, std::pair<int, int> light, int channels, std::uint64_t seed,
                            bool independent, int threads) {
        ImageStack s;
        {
          py::gil_scoped_release release;
          s = makePatterns(kind, count, {light.first, light.second}, channels, seed, independent, threads);
        }
        return toArray(std::move(s));
      },
      py::arg("kind"), py::arg("count"), py::arg("light_size"), py::arg("channels") = 1, py::arg("seed") = 0,
      py::arg("independent_channels") = false, py::arg("threads") = 0,
      "Illumination ensemble (count, H_l, W_l, channels) float32; light_size is (W_l, H_l).");

  auto noise = py::class_<NoiseModel>(m, "NoiseModel", R"doc(
Noise of simulated observations. kind NONE; GAUSSIAN: y + level * RMS_c * N(0, 1), RMS_c the RMS of the
clean channel c over all frames and pixels; POISSON_GAUSSIAN: gain * Poisson(y / gain) + read_noise * N(0, 1).
Then values above clip are set to clip when clip > 0.)doc");
  py::enum_<NoiseModel::Kind>(noise, "Kind")
      .value("NONE", NoiseModel::None)
      .value("GAUSSIAN", NoiseModel::Gaussian)
      .value("POISSON_GAUSSIAN", NoiseModel::PoissonGaussian);
  noise.def(py::init([](NoiseModel::Kind kind, double level, double gain, double readNoise, double clip,
                        std::uint64_t seed) {
             NoiseModel n;
             n.kind = kind;
             n.level = level;
             n.gain = gain;
             n.readNoise = readNoise;
             n.clip = clip;
             n.seed = seed;
             return n;
           }),
           py::kw_only(), py::arg("kind") = NoiseModel::Gaussian, py::arg("level") = 0.01, py::arg("gain") = 1e-3,
           py::arg("read_noise") = 0.0, py::arg("clip") = 0.0, py::arg("seed") = 0)
      .def_readwrite("kind", &NoiseModel::kind)
      .def_readwrite("level", &NoiseModel::level)
      .def_readwrite("gain", &NoiseModel::gain)
      .def_readwrite("read_noise", &NoiseModel::readNoise)
      .def_readwrite("clip", &NoiseModel::clip)
      .def_readwrite("seed", &NoiseModel::seed)
      .def("__repr__", [](const NoiseModel& n) {
        const char* k = n.kind == NoiseModel::None ? "NONE" : n.kind == NoiseModel::Gaussian ? "GAUSSIAN" : "POISSON_GAUSSIAN";
        return detail::concat("NoiseModel(kind=", k, ", level=", n.level, ", gain=", n.gain, ", read_noise=",
                              n.readNoise, ", clip=", n.clip, ", seed=", n.seed, ")");
      });

  m.def("observe", [](const Ltm& ltm, py::object lights, const NoiseModel& noise, int threads) {
        FloatArray a = asFloatArray(lights, "observe: L");
        ConstStackView v = stackView(a, "observe: L (illuminations)");
        ImageStack out;
        {
          py::gil_scoped_release release;
          out = observe(ltm, v, noise, threads);
        }
        return toArray(std::move(out));
      },
      py::arg("ltm"), py::arg("L"), py::arg("noise"), py::arg("threads") = 0,
      "Y = T L (eq. 2) for every frame of L (P, H_l, W_l, C), plus noise: (P, H_c, W_c, C) float32.");

  m.def("add_noise", [](py::object Y, const NoiseModel& noise, int threads) {
        FloatArray a = asFloatArray(Y, "add_noise: Y");
        ConstStackView v = stackView(a, "add_noise: Y (observations)");
        std::vector<float> data(a.data(), a.data() + a.size());
        {
          py::gil_scoped_release release;
          addNoise(StackView(data.data(), v.count, v.height, v.width, v.channels), noise, threads);
        }
        return ownArray(std::move(data), {v.count, v.height, v.width, v.channels});
      },
      py::arg("Y"), py::arg("noise"), py::arg("threads") = 0,
      "A noisy copy of clean observations Y (P, H, W, C), as observe() adds it.");
}

}  // namespace vitrail::python
