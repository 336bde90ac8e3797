// Compares the firmware's printed calibrations with the host's: 1e-3 relative per R and per b.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

namespace {

// name -> value, from lines "name 0xBITS decimal".
std::map<std::string, float> read_values(const char* path) {
  std::map<std::string, float> v;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::string name, bits;
    if (!(ls >> name >> bits) || bits.rfind("0x", 0) != 0) continue;
    const auto u = static_cast<std::uint32_t>(std::stoul(bits, nullptr, 16));
    float f;
    std::memcpy(&f, &u, sizeof f);
    v[name] = f;
  }
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s HOST.txt TARGET.txt\n", argv[0]);
    return 2;
  }
  const auto host = read_values(argv[1]);
  const auto target = read_values(argv[2]);
  if (host.empty()) {
    std::fprintf(stderr, "no values in %s\n", argv[1]);
    return 1;
  }
  // Group "akf.R12" -> "akf.R": relative error of each group's vector.
  std::map<std::string, std::pair<double, double>> groups;  // |diff|², |host|²
  for (const auto& [name, h] : host) {
    const auto it = target.find(name);
    if (it == target.end()) {
      std::fprintf(stderr, "target output lacks %s\n", name.c_str());
      return 1;
    }
    const std::string group = name.substr(0, name.find('.') + 2);
    const double d = static_cast<double>(it->second) - static_cast<double>(h);
    groups[group].first += d * d;
    groups[group].second += static_cast<double>(h) * static_cast<double>(h);
  }
  int bad = 0;
  for (const auto& [group, s] : groups) {
    const double rel = std::sqrt(s.first / s.second);
    const bool ok = rel <= 1e-3;
    std::printf("%-16s relative difference %.3e %s\n", group.c_str(), rel, ok ? "ok" : "FAIL");
    bad += !ok;
  }
  return bad ? 1 : 0;
}
