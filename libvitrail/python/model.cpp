// SPDX-License-Identifier: Apache-2.0
// Bindings of the geometry and LTM model: BandGeometry, Ltm.
#include "common.h"
#include "vitrail/model/geometry.h"
#include "vitrail/model/ltm.h"
#include "vitrail/relight/relight.h"

#include <pybind11/operators.h>

namespace vitrail::python {

namespace {

Size2 toSize(const std::pair<int, int>& wh) { return {wh.first, wh.second}; }

py::dict metadataDict(const Metadata& md) {
  py::dict d;
  for (const auto& [k, v] : md) std::visit([&](const auto& x) { d[py::str(k)] = x; }, v);
  return d;
}

std::vector<py::ssize_t> bandShape(const Ltm& t) {
  const BandGeometry& g = t.geometry();
  std::vector<py::ssize_t> s{g.camera().height, g.camera().width, t.channels()};
  if (t.coupling() == Coupling::Coupled) s.push_back(t.channels());
  s.push_back(g.window());
  s.push_back(g.window());
  return s;
}

}  // namespace

void bindModel(py::module_& m) {
  py::class_<BandGeometry>(m, "BandGeometry", R"doc(
Geometry of a banded light transport matrix.

camera_size and light_size are (width, height). Camera pixel (x, y) has centre (x+0.5, y+0.5)
and maps to the light plane at u = (x+0.5) W_l/W_c, v = (y+0.5) H_l/H_c, unless `affine` — six
numbers (a, b, c, d, e, f) with u = a x + b y + c, v = d x + e y + f — replaces that map. Its
window is the window x window block of light pixels centred on (floor(u), floor(v)); cells
outside the light plane are structural zeros.)doc")
      .def(py::init([](std::pair<int, int> camera, std::pair<int, int> light, int window,
                       std::optional<std::array<double, 6>> affine) {
             if (affine) return BandGeometry(toSize(camera), toSize(light), window, Affine2{*affine});
             return BandGeometry(toSize(camera), toSize(light), window);
           }),
           py::kw_only(), py::arg("camera_size"), py::arg("light_size"), py::arg("window"),
           py::arg("affine") = py::none())
      .def_property_readonly("camera_size", [](const BandGeometry& g) { return std::make_pair(g.camera().width, g.camera().height); })
      .def_property_readonly("light_size", [](const BandGeometry& g) { return std::make_pair(g.light().width, g.light().height); })
      .def_property_readonly("window", &BandGeometry::window)
      .def_property_readonly("nu", &BandGeometry::nu, "Cells per window, window**2.")
      .def_property_readonly("affine", [](const BandGeometry& g) -> py::object {
        if (!g.hasAffine()) return py::none();
        return py::cast(g.mapping().m);
      })
      .def_property_readonly("mapping", [](const BandGeometry& g) { return g.mapping().m; },
                             "The camera-to-light affine map in effect (a, b, c, d, e, f).")
      .def("anchor", [](const BandGeometry& g, int x, int y) { auto a = g.anchor(x, y); return std::make_pair(a.x, a.y); },
           py::arg("x"), py::arg("y"), "Light pixel (column, row) at the centre of camera pixel (x, y)'s window.")
      .def("light_position", [](const BandGeometry& g, int x, int y) { return g.lightPosition(x, y); },
           py::arg("x"), py::arg("y"), "Light-plane position (u, v) of the centre of camera pixel (x, y).")
      .def("cell_inside", [](const BandGeometry& g, int x, int y, int i, int j) {
             return g.cellInside(g.anchor(x, y), i, j);
           }, py::arg("x"), py::arg("y"), py::arg("i"), py::arg("j"),
           "Whether window cell (row i, column j) of camera pixel (x, y) lies on the light plane.")
      .def("with_window", &BandGeometry::withWindow, py::arg("window"))
      .def(py::self == py::self)
      .def(py::self != py::self)
      .def("__repr__", &BandGeometry::describe)
      .def(py::pickle(
          [](const BandGeometry& g) {
            return py::make_tuple(std::make_pair(g.camera().width, g.camera().height),
                                  std::make_pair(g.light().width, g.light().height), g.window(),
                                  g.hasAffine() ? py::cast(g.mapping().m) : py::none());
          },
          [](py::tuple t) {
            auto cam = t[0].cast<std::pair<int, int>>();
            auto light = t[1].cast<std::pair<int, int>>();
            const int w = t[2].cast<int>();
            if (t[3].is_none()) return BandGeometry(toSize(cam), toSize(light), w);
            return BandGeometry(toSize(cam), toSize(light), w, Affine2{t[3].cast<std::array<double, 6>>()});
          }));

  py::enum_<Coupling>(m, "Coupling")
      .value("PER_CHANNEL", Coupling::PerChannel)
      .value("COUPLED", Coupling::Coupled);

  py::class_<Ltm>(m, "Ltm", R"doc(
A banded light transport matrix: for each camera pixel and channel, the weights of its window.

band() is (H_c, W_c, C, w, w) — (H_c, W_c, C, C, w, w) for colour-coupled LTMs (eq. 12) — and
relight(light) computes y = T l for a light image (H_l, W_l, C) or (H_l, W_l, 1).)doc")
      .def_static("from_band", [](py::object band, const BandGeometry& g, bool coupled) {
            FloatArray a = asFloatArray(band, "Ltm.from_band: band");
            const int want = coupled ? 6 : 5;
            if (a.ndim() != want)
              throw py::value_error("Ltm.from_band: band must have shape (H_c, W_c, C, " +
                                    std::string(coupled ? "C, " : "") + "w, w), got " + shapeOf(a));
            const int C = int(a.shape(2));
            const auto H = a.shape(0), W = a.shape(1), w1 = a.shape(want - 2), w2 = a.shape(want - 1);
            if (H != g.camera().height || W != g.camera().width || w1 != g.window() || w2 != g.window() ||
                (coupled && a.shape(3) != C))
              throw py::value_error("Ltm.from_band: band shape " + shapeOf(a) + " does not fit " + g.describe());
            std::vector<float> data(a.data(), a.data() + a.size());
            py::gil_scoped_release release;
            return Ltm::fromBand(g, C, std::move(data), coupled ? Coupling::Coupled : Coupling::PerChannel);
          },
          py::arg("band"), py::arg("geometry"), py::arg("coupled") = false,
          "Builds an LTM from its band (weights on structural zeros must be 0).")
      .def_property_readonly("geometry", &Ltm::geometry)
      .def_property_readonly("channels", &Ltm::channels)
      .def_property_readonly("coupling", &Ltm::coupling)
      .def_property_readonly("kind", [](const Ltm&) { return "banded"; })
      .def("band", [](py::object self) {
            const Ltm& t = self.cast<const Ltm&>();
            // A read-only view into the LTM's storage: no copy, and the LTM stays alive.
            py::array_t<float> a(bandShape(t), t.band().data(), self);
            py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
            return a;
          },
          "The weights, (H_c, W_c, C, w, w) float32, read-only (copy it to modify).")
      .def("relight", [](const Ltm& t, py::object light, int threads) {
            FloatArray a = asFloatArray(light, "Ltm.relight: light");
            ConstImageView v = imageView(a, "Ltm.relight: light");
            Image out;
            {
              py::gil_scoped_release release;
              out = relight(t, v, threads);
            }
            return toArray(std::move(out));
          },
          py::arg("light"), py::arg("threads") = 0,
          "y = T l: relights under a light image (H_l, W_l, C) or (H_l, W_l, 1); returns (H_c, W_c, C).")
      .def("relight_stack", [](const Ltm& t, py::object lights, int threads) {
            FloatArray a = asFloatArray(lights, "Ltm.relight_stack: lights");
            ConstStackView v = stackView(a, "Ltm.relight_stack: lights");
            ImageStack out;
            {
              py::gil_scoped_release release;
              out = relightStack(t, v, threads);
            }
            return toArray(std::move(out));
          },
          py::arg("lights"), py::arg("threads") = 0, "Relights every frame of (P, H_l, W_l, C): returns (P, H_c, W_c, C).")
      .def_property_readonly("metadata", [](const Ltm& t) { return metadataDict(t.metadata()); },
                             "Provenance and diagnostics (method, patterns, flags, warnings).")
      .def("set_metadata", [](Ltm& t, const std::string& key, MetaValue v) { t.metadata()[key] = std::move(v); },
           py::arg("key"), py::arg("value"))
      .def_property_readonly("nonzeros", &Ltm::nonZeros)
      .def_property_readonly("nbytes", &Ltm::bandBytes)
      .def("__repr__", [](const Ltm& t) {
        return "Ltm(" + t.geometry().describe() + ", channels=" + std::to_string(t.channels()) +
               (t.coupling() == Coupling::Coupled ? ", coupled" : "") + ")";
      });
}

}  // namespace vitrail::python
