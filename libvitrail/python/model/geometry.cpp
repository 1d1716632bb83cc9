// SPDX-License-Identifier: Apache-2.0
// Bindings of model/geometry.h: BandGeometry.
#include <pybind11/operators.h>

#include <cmath>

#include "../common.h"
#include "vitrail/model/geometry.h"

namespace vitrail::python {

namespace {

Size2 toSize(const std::pair<int, int>& wh) { return {wh.first, wh.second}; }

Homography2 toHomography(const py::handle& obj) {
  auto a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(obj);
  if (!a || a.size() != 9 || !(a.ndim() == 1 || (a.ndim() == 2 && a.shape(0) == 3 && a.shape(1) == 3)))
    throw py::value_error("BandGeometry: homography must be a 3x3 matrix (or 9 numbers, row-major), got " +
                          (a ? shapeOf(a) : std::string("a non-array")));
  Homography2 h;
  std::copy(a.data(), a.data() + 9, h.m.begin());
  return h;
}

std::shared_ptr<const DenseMap> toDenseMap(const py::handle& obj, Size2 camera) {
  const FloatArray a = asFloatArray(obj, "BandGeometry: camera_to_light");
  if (a.ndim() != 3 || a.shape(2) != 2 || a.shape(0) != camera.height || a.shape(1) != camera.width)
    throw py::value_error(detail::concat("BandGeometry: camera_to_light must have shape (H_c, W_c, 2) = (", camera.height,
                                         ", ", camera.width, ", 2), got ", shapeOf(a)));
  auto map = std::make_shared<DenseMap>();
  map->size = camera;
  map->uv.assign(a.data(), a.data() + a.size());
  return map;
}

py::object homographyArray(const BandGeometry& g) {
  if (g.mapKind() == MapKind::Dense) return py::none();
  const auto h = g.homography().m;
  py::array_t<double> out({3, 3});
  std::copy(h.begin(), h.end(), out.mutable_data());
  return out;
}

py::object denseArray(const BandGeometry& g) {
  if (!g.denseMap()) return py::none();
  const Size2 c = g.camera();
  py::array_t<float> out({py::ssize_t(c.height), py::ssize_t(c.width), py::ssize_t(2)});
  std::copy(g.denseMap()->uv.begin(), g.denseMap()->uv.end(), out.mutable_data());
  return out;
}

BandGeometry make(std::pair<int, int> camera, std::pair<int, int> light, int window, const py::object& affine,
                  const py::object& homography, const py::object& cameraToLight) {
  const int given = int(!affine.is_none()) + int(!homography.is_none()) + int(!cameraToLight.is_none());
  if (given > 1) throw py::value_error("BandGeometry: give at most one of affine, homography and camera_to_light");
  if (!affine.is_none()) {
    std::array<double, 6> a;
    try {
      a = affine.cast<std::array<double, 6>>();
    } catch (const py::cast_error&) {
      throw py::type_error("BandGeometry: affine must be six numbers (a, b, c, d, e, f), got " +
                           std::string(py::repr(affine)));
    }
    return BandGeometry(toSize(camera), toSize(light), window, Affine2{a});
  }
  if (!homography.is_none()) return BandGeometry(toSize(camera), toSize(light), window, toHomography(homography));
  if (!cameraToLight.is_none())
    return BandGeometry(toSize(camera), toSize(light), window, toDenseMap(cameraToLight, toSize(camera)));
  return BandGeometry(toSize(camera), toSize(light), window);
}

}  // namespace

void bindModelGeometry(py::module_& m) {
  py::class_<BandGeometry>(m, "BandGeometry", R"doc(
Geometry of a banded light transport matrix.

camera_size and light_size are (width, height). Camera pixel (x, y) has centre (x+0.5, y+0.5)
and maps to the light plane at u = (x+0.5) W_l/W_c, v = (y+0.5) H_l/H_c, unless one of these
replaces that map:

- `affine`: six numbers (a, b, c, d, e, f) with u = a x + b y + c, v = d x + e y + f;
- `homography`: a 3x3 matrix H with (u', v', w') = H (x, y, 1), u = u'/w', v = v'/w' (a camera
  in perspective; points with w' <= 0 see no light plane);
- `camera_to_light`: a float32 array (H_c, W_c, 2) of measured (u, v) per camera pixel centre
  (lens distortion, refraction: see vitrail.calibrate); NaN marks a pixel that sees no light plane.

Its window is the window x window block of light pixels centred on (floor(u), floor(v)); cells
outside the light plane are structural zeros, and the rows of pixels that see no light plane are
zero.)doc")
      .def(py::init(&make), py::kw_only(), py::arg("camera_size"), py::arg("light_size"), py::arg("window"),
           py::arg("affine") = py::none(), py::arg("homography") = py::none(), py::arg("camera_to_light") = py::none())
      .def_property_readonly("camera_size", [](const BandGeometry& g) { return std::make_pair(g.camera().width, g.camera().height); })
      .def_property_readonly("light_size", [](const BandGeometry& g) { return std::make_pair(g.light().width, g.light().height); })
      .def_property_readonly("window", &BandGeometry::window)
      .def_property_readonly("nu", &BandGeometry::nu, "Cells per window, window**2.")
      .def_property_readonly("map_kind", [](const BandGeometry& g) { return mapKindName(g.mapKind()); },
                             "'scaling' (the default), 'affine', 'homography' or 'dense'.")
      .def_property_readonly("affine", [](const BandGeometry& g) -> py::object {
        if (!g.hasAffine()) return py::none();
        return py::cast(g.mapping().m);
      })
      .def_property_readonly("mapping", [](const BandGeometry& g) { return g.mapping().m; },
                             "The camera-to-light affine map in effect (a, b, c, d, e, f); ValueError for a "
                             "homography or dense map.")
      .def_property_readonly("homography", &homographyArray,
                             "The 3x3 homography in the map's own frame (affine maps embedded), None for a dense map.")
      .def_property_readonly("camera_to_light", &denseArray, "The dense map (H_c, W_c, 2), or None.")
      .def_property_readonly("camera_offset", [](const BandGeometry& g) { return std::make_pair(g.cameraOffset().x, g.cameraOffset().y); },
                             "Where camera pixel (0, 0) lies in the homography's frame (crops and tiles).")
      .def_property_readonly("light_offset", [](const BandGeometry& g) { return std::make_pair(g.lightOffset().x, g.lightOffset().y); },
                             "Where light pixel (0, 0) lies in the map's frame (crops and tiles).")
      .def_property_readonly("blind_pixels", &BandGeometry::blindPixels,
                             "How many camera pixels see no light plane (their rows of T are zero).")
      .def("anchor", [](const BandGeometry& g, int x, int y) { auto a = g.anchor(x, y); return std::make_pair(a.x, a.y); },
           py::arg("x"), py::arg("y"), "Light pixel (column, row) at the centre of camera pixel (x, y)'s window.")
      .def("light_position", [](const BandGeometry& g, int x, int y) {
             if (x < 0 || y < 0 || x >= g.camera().width || y >= g.camera().height)
               throw OutOfRange(detail::concat("BandGeometry.light_position: camera pixel (", x, ", ", y, ") outside ",
                                               g.camera().width, "x", g.camera().height));
             return g.lightPosition(x, y);
           }, py::arg("x"), py::arg("y"),
           "Light-plane position (u, v) of the centre of camera pixel (x, y); NaN when it sees no light plane.")
      .def("sees_light", [](const BandGeometry& g, int x, int y) {
             g.anchor(x, y);  // range check
             return g.seesLight(x, y);
           }, py::arg("x"), py::arg("y"), "Whether camera pixel (x, y) sees the light plane.")
      .def("light_mask", [](const BandGeometry& g) {
             const Size2 c = g.camera();
             py::array_t<bool> out({py::ssize_t(c.height), py::ssize_t(c.width)});
             bool* d = out.mutable_data();
             for (int y = 0; y < c.height; ++y)
               for (int x = 0; x < c.width; ++x) d[std::size_t(y) * c.width + x] = g.seesLight(x, y);
             return out;
           }, "(H_c, W_c) bool: which camera pixels see the light plane.")
      .def("light_positions", [](const BandGeometry& g) {
             const Size2 c = g.camera();
             py::array_t<double> out({py::ssize_t(c.height), py::ssize_t(c.width), py::ssize_t(2)});
             double* d = out.mutable_data();
             for (int y = 0; y < c.height; ++y)
               for (int x = 0; x < c.width; ++x) {
                 const auto uv = g.lightPosition(x, y);
                 d[2 * (std::size_t(y) * c.width + x)] = uv[0];
                 d[2 * (std::size_t(y) * c.width + x) + 1] = uv[1];
               }
             return out;
           }, "(H_c, W_c, 2) float64: light_position of every camera pixel.")
      .def("cell_inside", [](const BandGeometry& g, int x, int y, int i, int j) {
             return g.cellInside(g.anchor(x, y), i, j);
           }, py::arg("x"), py::arg("y"), py::arg("i"), py::arg("j"),
           "Whether window cell (row i, column j) of camera pixel (x, y) lies on the light plane.")
      .def("with_window", &BandGeometry::withWindow, py::arg("window"))
      .def("cropped", [](const BandGeometry& g, int x0, int y0, std::pair<int, int> camera, int lx0, int ly0,
                         std::pair<int, int> light) { return g.cropped(x0, y0, toSize(camera), lx0, ly0, toSize(light)); },
           py::arg("x0"), py::arg("y0"), py::arg("camera_size"), py::arg("light_x0") = 0, py::arg("light_y0") = 0,
           py::arg("light_size"),
           "The geometry of a camera region against a light region (homography and dense maps): anchors are "
           "exactly the original's minus (light_x0, light_y0).")
      .def(py::self == py::self)
      .def(py::self != py::self)
      .def("__repr__", &BandGeometry::describe)
      .def(py::pickle(
          [](const BandGeometry& g) {
            return py::make_tuple(std::make_pair(g.camera().width, g.camera().height),
                                  std::make_pair(g.light().width, g.light().height), g.window(),
                                  g.hasAffine() ? py::cast(g.mapping().m) : py::none(),
                                  g.mapKind() == MapKind::Homography ? homographyArray(g) : py::none(), denseArray(g),
                                  std::make_pair(g.cameraOffset().x, g.cameraOffset().y),
                                  std::make_pair(g.lightOffset().x, g.lightOffset().y));
          },
          [](py::tuple t) {
            auto cam = t[0].cast<std::pair<int, int>>();
            auto light = t[1].cast<std::pair<int, int>>();
            const int w = t[2].cast<int>();
            if (t.size() < 8) return make(cam, light, w, t[3], py::none(), py::none());
            auto co = t[6].cast<std::pair<int, int>>(), lo = t[7].cast<std::pair<int, int>>();
            if (!t[4].is_none()) {
              // A homography exactly as pickled: its sign was fixed by the geometry it came from.
              return BandGeometry({cam.first, cam.second}, {light.first, light.second}, w, toHomography(t[4]),
                                  {co.first, co.second}, {lo.first, lo.second});
            }
            BandGeometry g = make(cam, light, w, t[3], t[4], t[5]);
            if (!g.isAffine()) g = g.withOffsets({co.first, co.second}, {lo.first, lo.second});
            return g;
          }));
}

}  // namespace vitrail::python
