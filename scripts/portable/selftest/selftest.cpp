// Exercises the parts of the portable dependency prefix that vitrail uses:
// an OCIO config parsed from YAML (yaml-cpp, pystring; expat is linked for the
// XML LUT readers but not exercised) with a
// processor applied on the CPU, and an EXR written and read back (OpenEXR,
// IlmThread, zlib, Imath half). Built twice: as the shared object whose
// dependencies build_deps.sh inspects, and (SELFTEST_MAIN) as the program
// that runs it.

#include <cstdio>

extern "C" int vitrail_portable_selftest(const char* exr_path);

#ifdef SELFTEST_MAIN

#include <cstdlib>
#include <string>

int main(int argc, char** argv) {
  std::string path = argc > 1 ? argv[1] : "";
  if (path.empty()) {
    const char* tmp = std::getenv("TMPDIR");
    path = std::string(tmp && *tmp ? tmp : "/tmp") + "/vitrail_portable_selftest.exr";
  }
  const int rc = vitrail_portable_selftest(path.c_str());
  std::remove(path.c_str());
  std::printf("selftest: %s\n", rc == 0 ? "OK" : "FAILED");
  return rc;
}

#else

#include <cmath>
#include <exception>
#include <sstream>
#include <vector>

#include <Imath/half.h>
#include <OpenColorIO/OpenColorIO.h>
#include <OpenEXR/IlmThreadPool.h>
#include <OpenEXR/ImfArray.h>
#include <OpenEXR/ImfRgbaFile.h>

namespace OCIO = OCIO_NAMESPACE;

namespace {

// Two colour spaces: "scaled" is the reference scaled per channel by 2, 3, 4
// (and offset in blue), so lin -> scaled is exactly that matrix.
const char* kConfig = R"(ocio_profile_version: 2
roles:
  default: lin
  scene_linear: lin
file_rules:
  - !<Rule> {name: Default, colorspace: default}
displays:
  sRGB:
    - !<View> {name: Raw, colorspace: lin}
colorspaces:
  - !<ColorSpace>
    name: lin
    family: ""
    isdata: false
  - !<ColorSpace>
    name: scaled
    from_scene_reference: !<MatrixTransform> {matrix: [2, 0, 0, 0, 0, 3, 0, 0, 0, 0, 4, 0, 0, 0, 0, 1], offset: [0, 0, 0.5, 0]}
)";

bool near(float a, float b, float tol) { return std::fabs(a - b) <= tol; }

int testOcio() {
  std::istringstream yaml(kConfig);
  OCIO::ConstConfigRcPtr config = OCIO::Config::CreateFromStream(yaml);
  config->validate();
  OCIO::ConstCPUProcessorRcPtr cpu =
      config->getProcessor("lin", "scaled")->getDefaultCPUProcessor();
  float rgb[3] = {0.25f, 0.5f, 0.125f};
  cpu->applyRGB(rgb);
  std::printf("ocio %s: lin (0.25, 0.5, 0.125) -> scaled (%g, %g, %g)\n",
              OCIO::GetVersion(), rgb[0], rgb[1], rgb[2]);
  return near(rgb[0], 0.5f, 1e-6f) && near(rgb[1], 1.5f, 1e-6f) && near(rgb[2], 1.0f, 1e-6f) ? 0 : 1;
}

int testExr(const char* path) {
  const int w = 37, h = 23;  // odd sizes: several ZIP blocks, partial last one
  // Two worker threads: IlmThread (pthread) takes part in the I/O.
  IlmThread::ThreadPool::globalThreadPool().setNumThreads(2);

  Imf::Array2D<Imf::Rgba> out(h, w);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      out[y][x] = Imf::Rgba(half(x / float(w)), half(y / float(h)), half(0.5f * (x + y)), half(1.0f));
  {
    Imf::RgbaOutputFile file(path, w, h, Imf::WRITE_RGBA, 1.0f, Imath::V2f(0, 0), 1.0f,
                             Imf::INCREASING_Y, Imf::ZIP_COMPRESSION, 2);
    file.setFrameBuffer(&out[0][0], 1, w);
    file.writePixels(h);
  }

  Imf::RgbaInputFile file(path, 2);
  const Imath::Box2i dw = file.dataWindow();
  const int rw = dw.max.x - dw.min.x + 1, rh = dw.max.y - dw.min.y + 1;
  if (rw != w || rh != h) return 1;
  Imf::Array2D<Imf::Rgba> in(h, w);
  file.setFrameBuffer(&in[0][0] - dw.min.x - dw.min.y * w, 1, w);
  file.readPixels(dw.min.y, dw.max.y);
  int mismatches = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const Imf::Rgba &a = out[y][x], &b = in[y][x];
      mismatches += a.r.bits() != b.r.bits() || a.g.bits() != b.g.bits() ||
                    a.b.bits() != b.b.bits() || a.a.bits() != b.a.bits();
    }
  std::printf("openexr: %dx%d ZIP RGBA half written and read back, %d mismatching pixels; "
              "half(1/3) = %g\n", w, h, mismatches, float(half(1.0f / 3.0f)));
  return mismatches == 0 ? 0 : 1;
}

}  // namespace

extern "C" __attribute__((visibility("default"))) int vitrail_portable_selftest(const char* exr_path) {
  try {
    return testOcio() | testExr(exr_path);
  } catch (const std::exception& e) {
    // Also proves that exceptions cross the statically linked libraries.
    std::fprintf(stderr, "selftest: exception: %s\n", e.what());
    return 2;
  }
}

#endif
