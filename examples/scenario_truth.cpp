// Generates the paper's scenario and prints its truth, noise floor and the x <-> (R, b) round trip.
#include <magarray/magarray.hpp>
#include <magarray/sim/dataset.hpp>

#include <cstdio>
#include <cstdlib>

namespace {

void print_matrix(const char* name, const Eigen::Matrix3d& M) {
  std::printf("%s =\n", name);
  for (int r = 0; r < 3; ++r) std::printf("  [% .4f % .4f % .4f]\n", M(r, 0), M(r, 1), M(r, 2));
}

void print_vector(const char* name, const Eigen::Vector3d& v) {
  std::printf("%s = [% .4f % .4f % .4f]\n", name, v(0), v(1), v(2));
}

}  // namespace

int main(int argc, char** argv) {
  magarray::sim::ScenarioParams p;  // the paper's Sec. IV.A defaults
  if (argc > 1) p.seed = std::strtoull(argv[1], nullptr, 10);
  const auto d = magarray::sim::generate<double, 32>(p);
  const auto& t = d.truth;
  const double F = p.field_norm;

  std::printf("magarray %s: the paper's scenario, seed %llu, N = 32, M = %llu\n",
              MAGARRAY_VERSION_STRING, static_cast<unsigned long long>(p.seed),
              static_cast<unsigned long long>(p.samples));
  print_vector("field unit vector m^n/F (ENU)", t.field_nav / F);
  print_matrix("R of eq. (30), (C Cᵀ)⁻¹", (p.C * p.C.transpose()).inverse());
  print_matrix("array truth R̄ = (C̄ C̄ᵀ)⁻¹", t.R_bar);
  print_vector("array truth b̄ / F", t.b_bar / F);
  print_matrix("sensor #1 truth R", t.R_sensor(0));
  print_vector("sensor #1 truth b / F", t.b_sensor(0) / F);

  const Eigen::Matrix3d Cbar_inv = t.C_bar.inverse();
  const double floor1 = magarray::magnitude_noise_floor(Cbar_inv, p.noise_std, F, d.field_body);
  std::printf("normalized magnitude noise floor: sensor #1 %.5f, array (σ/√32) %.5f\n", floor1,
              floor1 / std::sqrt(32.0));
  // The true calibration on the noisy data meets that floor.
  const auto cal = magarray::Calibration<double>::from_ellipsoid(t.R_bar, t.b_bar, F);
  const auto st = magarray::magnitude_statistics(*cal, d.average());
  std::printf("array magnitude std with the true calibration: %.5f\n", st.std());

  // x <-> (R, b) round trip (eqs. 18, 25-27).
  const Eigen::Matrix<double, 9, 1> x = magarray::ellipsoid_parameters(t.R_bar, t.b_bar, F);
  const auto back = magarray::ellipsoid_from_parameters(x, F);
  if (!back) {
    std::puts("round trip failed");
    return 1;
  }
  std::printf("x = [");
  for (int i = 0; i < 9; ++i) std::printf("%s%.6g", i ? " " : "", x(i));
  std::printf("]\nround trip: |ΔR|/|R| = %.2e, |Δb|/|b| = %.2e\n",
              (back->R - t.R_bar).norm() / t.R_bar.norm(),
              (back->b - t.b_bar).norm() / t.b_bar.norm());
  print_matrix("C̄⁻¹ (symmetric root of R̄)", cal->Cinv);
  return 0;
}
