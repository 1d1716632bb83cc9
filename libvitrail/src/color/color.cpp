// SPDX-License-Identifier: Apache-2.0
// Colour management over OpenColorIO 2.1. OCIO appears only in this file (pimpl), so that
// libvitrail's public headers do not carry it into the Blender add-on, whose bpy bundles its
// own OCIO (the versioned namespaces OpenColorIO_v2_1 / _v2_4 keep the two apart).
#include "vitrail/color/color.h"

#include <OpenColorIO/OpenColorIO.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>

#include "vitrail/model/error.h"
#include "vitrail/model/parallel.h"

#if defined(__unix__) || defined(__APPLE__)
#include <dlfcn.h>
#define VITRAIL_HAVE_DLADDR 1
#endif

namespace OCIO = OCIO_NAMESPACE;
namespace fs = std::filesystem;

namespace vitrail {

struct ColorProcessor::Impl {
  OCIO::ConstCPUProcessorRcPtr cpu;
  std::string source, destination;
  bool noOp = false;
};

struct ColorConfig::Impl {
  OCIO::ConstConfigRcPtr config;
  std::string path;
};

namespace {

std::string quotedList(const std::vector<std::string>& names) {
  std::string s;
  for (const auto& n : names) s += (s.empty() ? "'" : ", '") + n + "'";
  return s.empty() ? "(none)" : s;
}

// OCIO reports a missing file and a malformed one with the same exception type (and says
// little about why a file could not be opened), so readability is checked here first.
void checkReadable(const std::string& path, const std::string& origin) {
  if (path.empty()) throw IoError("cannot read OCIO config: empty path" + origin);
  const std::string what = "OCIO config '" + path + "'" + origin;
  std::error_code ec;
  const auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw IoError("cannot read " + what + ": no such file");
  if (fs::is_directory(st)) throw IoError("cannot read " + what + ": is a directory, expected a .ocio file");
  std::ifstream in(path);
  if (!in) throw IoError("cannot read " + what + ": " + std::strerror(errno));
}

std::string envPath(const char* name) {
  const char* v = std::getenv(name);
  return v ? std::string(v) : std::string();
}

/// Directory of the binary (shared object or executable) that holds libvitrail's code.
std::string moduleDirectory() {
#ifdef VITRAIL_HAVE_DLADDR
  Dl_info info{};
  if (dladdr(reinterpret_cast<void*>(&moduleDirectory), &info) != 0 && info.dli_fname && *info.dli_fname) {
    std::error_code ec;
    fs::path p = fs::weakly_canonical(fs::path(info.dli_fname), ec);
    if (ec) p = fs::path(info.dli_fname);
    return p.parent_path().string();
  }
#endif
  return {};
}

std::vector<std::string> builtinCandidates() {
  std::vector<std::string> out;
  const std::string dir = moduleDirectory();
  if (!dir.empty()) {
    // Installed wheel: the extension sits in site-packages/vitrail/, the config beside it.
    out.push_back((fs::path(dir) / "ocio_configs" / "vitrail.ocio").string());
    // Installed executables: <prefix>/bin/ and <prefix>/share/vitrail/.
    out.push_back((fs::path(dir) / ".." / "share" / "vitrail" / "ocio_configs" / "vitrail.ocio").lexically_normal().string());
  }
#ifdef VITRAIL_OCIO_CONFIG_DIR
  out.push_back((fs::path(VITRAIL_OCIO_CONFIG_DIR) / "vitrail.ocio").string());
#endif
  return out;
}

/// Rethrows an OCIO exception as the library's own: a missing file is an IoError, the rest
/// means the config (or a transform in it) is unusable.
[[noreturn]] void rethrowOcio(const std::string& context) {
  try {
    throw;
  } catch (const OCIO::ExceptionMissingFile& e) {
    throw IoError(context + ": " + e.what());
  } catch (const OCIO::Exception& e) {
    throw FormatError(context + ": " + e.what());
  }
}

}  // namespace

// --- ColorProcessor ----------------------------------------------------------------------

void ColorProcessor::apply(ImageView image, int threads) const {
  require(image.channels == 3 || image.channels == 4,
          "ColorProcessor::apply: expected 3 (RGB) or 4 (RGBA) channels, got ", image.channels);
  require(image.height >= 0 && image.width >= 0, "ColorProcessor::apply: negative image size (",
          image.height, ", ", image.width, ")");
  const int nt = resolveThreads(threads);  // validates threads >= 0
  if (image.count() == 0 || impl_->noOp) return;
  require(image.data != nullptr, "ColorProcessor::apply: null image data");
  const OCIO::ConstCPUProcessorRcPtr& cpu = impl_->cpu;
  // OCIO is always handed three channels, with RGBA strides when there is alpha: its ops would
  // otherwise touch alpha (an identity gamma is still a pow), and alpha must stay bit-exact.
  const std::ptrdiff_t px = std::ptrdiff_t(sizeof(float)) * image.channels;
  auto run = [&](int row0, int rows) {
    OCIO::PackedImageDesc desc(image.pixel(row0, 0), image.width, rows, 3, OCIO::BIT_DEPTH_F32,
                               sizeof(float), px, px * image.width);
    cpu->apply(desc);
  };
  // Blocks of about 64k pixels: big enough that threading pays, small enough to balance.
  const int blockRows = std::max(1, int(65536 / std::max(1, image.width)));
  const int blocks = (image.height + blockRows - 1) / blockRows;
  try {
    if (blocks <= 1 || nt <= 1) {
      run(0, image.height);
      return;
    }
    parallelFor(0, blocks, nt, [&](std::int64_t b, int) {
      const int row0 = int(b) * blockRows;
      run(row0, std::min(blockRows, image.height - row0));
    });
  } catch (const OCIO::Exception& e) {
    throw Error(std::string("ColorProcessor::apply (") + impl_->source + " -> " + impl_->destination +
                "): " + e.what());
  }
}

Image ColorProcessor::applied(ConstImageView image, int threads) const {
  require(image.channels == 3 || image.channels == 4,
          "ColorProcessor::applied: expected 3 (RGB) or 4 (RGBA) channels, got ", image.channels);
  Image out(image.height, image.width, image.channels);
  if (image.count()) std::copy(image.data, image.data + image.count(), out.data());
  apply(out.view(), threads);
  return out;
}

bool ColorProcessor::isNoOp() const { return impl_->noOp; }
const std::string& ColorProcessor::source() const { return impl_->source; }
const std::string& ColorProcessor::destination() const { return impl_->destination; }

// --- ColorConfig -------------------------------------------------------------------------

std::shared_ptr<const ColorConfig::Impl> ColorConfig::load(const std::string& path, const std::string& origin) {
  checkReadable(path, origin);
  auto impl = std::make_shared<Impl>();
  impl->path = path;
  try {
    impl->config = OCIO::Config::CreateFromFile(path.c_str());
    impl->config->validate();
  } catch (const OCIO::Exception&) {
    rethrowOcio("invalid OCIO config '" + path + "'" + origin);
  }
  return impl;
}

ColorConfig::ColorConfig(const std::string& path) : impl_(load(path, "")) {}

std::string ColorConfig::builtinPath() {
  const auto candidates = builtinCandidates();
  for (const auto& c : candidates) {
    std::error_code ec;
    if (fs::is_regular_file(c, ec)) return c;
  }
  throw IoError("VITRAIL's OCIO config vitrail.ocio was not found; looked for " + quotedList(candidates) +
                ". Set VITRAIL_OCIO to a config file.");
}

ColorConfig ColorConfig::builtin() {
  static std::mutex mutex;
  static std::shared_ptr<const Impl> cached;
  const std::string path = builtinPath();
  std::lock_guard<std::mutex> lock(mutex);
  if (!cached || cached->path != path) cached = load(path, " (VITRAIL's built-in config)");
  return ColorConfig(cached);
}

std::string ColorConfig::currentPath(std::string* source) {
  for (const char* var : {"VITRAIL_OCIO", "OCIO"}) {
    std::string p = envPath(var);
    if (!p.empty()) {
      if (source) *source = var;
      return p;
    }
  }
  if (source) *source = "builtin";
  return builtinPath();
}

ColorConfig ColorConfig::current() {
  std::string source;
  const std::string path = currentPath(&source);
  if (source == "builtin") return builtin();
  static std::mutex mutex;
  static std::shared_ptr<const Impl> cached;
  std::lock_guard<std::mutex> lock(mutex);
  if (!cached || cached->path != path) {
    const std::string origin = " (named by $" + source + (source == "OCIO" ? "; set VITRAIL_OCIO to override)" : ")");
    cached = load(path, origin);
  }
  return ColorConfig(cached);
}

const std::string& ColorConfig::path() const { return impl_->path; }
std::string ColorConfig::name() const { return impl_->config->getName(); }
std::string ColorConfig::description() const { return impl_->config->getDescription(); }

std::vector<std::string> ColorConfig::colorSpaces() const {
  const auto& cfg = impl_->config;
  std::vector<std::string> out;
  const int n = cfg->getNumColorSpaces();
  out.reserve(std::size_t(n));
  for (int i = 0; i < n; ++i) out.emplace_back(cfg->getColorSpaceNameByIndex(i));
  return out;
}

bool ColorConfig::hasColorSpace(const std::string& name) const {
  return bool(impl_->config->getColorSpace(name.c_str()));
}

namespace {
OCIO::ConstColorSpaceRcPtr findSpace(const ColorConfig& self, const OCIO::ConstConfigRcPtr& cfg,
                                     const std::string& name) {
  auto cs = cfg->getColorSpace(name.c_str());
  if (!cs)
    throw InvalidArgument("unknown colour space '" + name + "' in OCIO config '" + self.path() +
                          "'; available: " + quotedList(self.colorSpaces()));
  return cs;
}
}  // namespace

std::string ColorConfig::canonicalName(const std::string& name) const {
  return findSpace(*this, impl_->config, name)->getName();
}

std::string ColorConfig::colorSpaceDescription(const std::string& name) const {
  return findSpace(*this, impl_->config, name)->getDescription();
}

std::string ColorConfig::colorSpaceFamily(const std::string& name) const {
  return findSpace(*this, impl_->config, name)->getFamily();
}

bool ColorConfig::isData(const std::string& name) const {
  return findSpace(*this, impl_->config, name)->isData();
}

std::string ColorConfig::role(const std::string& role) const {
  const auto& cfg = impl_->config;
  if (!cfg->hasRole(role.c_str())) return {};
  auto cs = cfg->getColorSpace(role.c_str());
  return cs ? std::string(cs->getName()) : std::string();
}

std::vector<std::string> ColorConfig::roles() const {
  const auto& cfg = impl_->config;
  std::vector<std::string> out;
  for (int i = 0; i < cfg->getNumRoles(); ++i) out.emplace_back(cfg->getRoleName(i));
  return out;
}

std::string ColorConfig::colorSpaceFromFilepath(const std::string& filepath) const {
  // A rule may name a role ("default", "scene_linear"): report the space it stands for.
  const std::string name = impl_->config->getColorSpaceFromFilepath(filepath.c_str());
  auto cs = impl_->config->getColorSpace(name.c_str());
  return cs ? std::string(cs->getName()) : name;
}

std::vector<std::string> ColorConfig::displays() const {
  const auto& cfg = impl_->config;
  std::vector<std::string> out;
  for (int i = 0; i < cfg->getNumDisplays(); ++i) out.emplace_back(cfg->getDisplay(i));
  return out;
}

std::string ColorConfig::defaultDisplay() const { return impl_->config->getDefaultDisplay(); }

namespace {
void checkDisplay(const ColorConfig& self, const OCIO::ConstConfigRcPtr& cfg, const std::string& display) {
  if (cfg->getDisplayAllByName(display.c_str()) < 0)
    throw InvalidArgument("unknown display '" + display + "' in OCIO config '" + self.path() +
                          "'; available: " + quotedList(self.displays()));
}
}  // namespace

std::vector<std::string> ColorConfig::views(const std::string& display) const {
  const auto& cfg = impl_->config;
  checkDisplay(*this, cfg, display);
  std::vector<std::string> out;
  for (int i = 0; i < cfg->getNumViews(display.c_str()); ++i) out.emplace_back(cfg->getView(display.c_str(), i));
  return out;
}

std::string ColorConfig::defaultView(const std::string& display) const {
  checkDisplay(*this, impl_->config, display);
  return impl_->config->getDefaultView(display.c_str());
}

namespace {
// A template so that the private ColorProcessor::Impl is named only by ColorConfig (a friend).
template <class ProcessorImpl>
std::shared_ptr<const ProcessorImpl> makeProcessor(const OCIO::ConstProcessorRcPtr& p, std::string src,
                                                   std::string dst) {
  auto impl = std::make_shared<ProcessorImpl>();
  // Lossless: compose matrices and drop identities, but no fast pow/log approximations
  // (OCIO's default), which would cost ~1e-5 relative error on the sRGB and log curves.
  impl->cpu = p->getOptimizedCPUProcessor(OCIO::BIT_DEPTH_F32, OCIO::BIT_DEPTH_F32, OCIO::OPTIMIZATION_LOSSLESS);
  impl->noOp = impl->cpu->isNoOp();
  impl->source = std::move(src);
  impl->destination = std::move(dst);
  return impl;
}
}  // namespace

ColorProcessor ColorConfig::processor(const std::string& src, const std::string& dst) const {
  const auto& cfg = impl_->config;
  auto s = findSpace(*this, cfg, src);
  auto d = findSpace(*this, cfg, dst);
  try {
    return ColorProcessor(makeProcessor<ColorProcessor::Impl>(cfg->getProcessor(s, d), src, dst));
  } catch (const OCIO::Exception&) {
    rethrowOcio("cannot convert '" + src + "' to '" + dst + "' with OCIO config '" + path() + "'");
  }
}

ColorProcessor ColorConfig::displayProcessor(const std::string& src, const std::string& display,
                                             const std::string& view) const {
  const auto& cfg = impl_->config;
  auto s = findSpace(*this, cfg, src);
  checkDisplay(*this, cfg, display);
  std::string v = view.empty() ? std::string(cfg->getDefaultView(display.c_str())) : view;
  bool known = false;
  for (auto type : {OCIO::VIEW_DISPLAY_DEFINED, OCIO::VIEW_SHARED})
    for (int i = 0; i < cfg->getNumViews(type, display.c_str()); ++i)
      known = known || v == cfg->getView(type, display.c_str(), i);
  if (!known)
    throw InvalidArgument("unknown view '" + v + "' of display '" + display + "' in OCIO config '" + path() +
                          "'; available: " + quotedList(views(display)));
  try {
    auto t = OCIO::DisplayViewTransform::Create();
    t->setSrc(s->getName());
    t->setDisplay(display.c_str());
    t->setView(v.c_str());
    return ColorProcessor(makeProcessor<ColorProcessor::Impl>(cfg->getProcessor(t), src, display + " / " + v));
  } catch (const OCIO::Exception&) {
    rethrowOcio("cannot build the display transform '" + src + "' -> '" + display + "' / '" + v +
                "' with OCIO config '" + path() + "'");
  }
}

Image ColorConfig::convert(ConstImageView image, const std::string& src, const std::string& dst,
                           int threads) const {
  return processor(src, dst).applied(image, threads);
}

void ColorConfig::applyDisplay(ImageView image, const std::string& inputSpace, const std::string& display,
                               const std::string& view, int threads) const {
  displayProcessor(inputSpace, display, view).apply(image, threads);
  // Previews get quantised next: keep them in range and free of NaN (which a cast would turn
  // into garbage codes). Alpha is clamped too: it is a [0, 1] quantity.
  float* p = image.data;
  const std::size_t n = image.count();
  for (std::size_t i = 0; i < n; ++i) {
    const float v = p[i];
    p[i] = v > 0.f ? (v < 1.f ? v : 1.f) : 0.f;  // NaN fails v > 0 and becomes 0
  }
}

}  // namespace vitrail
