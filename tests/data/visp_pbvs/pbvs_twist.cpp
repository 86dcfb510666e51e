// Reference twists of ViSP's position-based servo for a few poses, printed as JSON.
//
// Features: vpFeatureTranslation(cdMc) and vpFeatureThetaU(cdRc) built from the pose of the
// current camera in the desired one, desired features zero; eye-in-hand, current interaction
// matrix, constant gain. For each pose the program prints cdMc (pose vector t, theta-u), the
// feature vector, the 6x6 interaction matrix and the twist of vpServo::computeControlLaw().
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpPoseVector.h>
#include <visp3/visual_features/vpFeatureThetaU.h>
#include <visp3/visual_features/vpFeatureTranslation.h>
#include <visp3/vs/vpServo.h>
#include <cstdio>

static void print_vector(const char* key, const vpColVector& v) {
  std::printf("\"%s\": [", key);
  for (unsigned i = 0; i < v.getRows(); ++i) std::printf("%s%.17g", i ? ", " : "", v[i]);
  std::printf("]");
}

int main() {
  const double lambda = 0.7;
  // cdMc as (tx, ty, tz, theta-u x, y, z): metres and radians
  const double poses[][6] = {
      {0.1, -0.2, 0.3, 0.05, -0.1, 0.2},
      {-0.5, 0.25, -0.4, 0.6, 0.3, -0.9},
      {1.2, 0.8, -1.5, -1.2, 1.0, 0.7},
      {0.0, 0.0, 0.2, 0.0, 0.0, 2.8},
      {0.3, -0.7, 0.05, 1.9, -1.1, 1.4},
  };
  std::printf("{\n  \"lambda\": %.17g,\n  \"cases\": [\n", lambda);
  const unsigned n = sizeof(poses) / sizeof(poses[0]);
  for (unsigned k = 0; k < n; ++k) {
    vpPoseVector pv(poses[k][0], poses[k][1], poses[k][2], poses[k][3], poses[k][4], poses[k][5]);
    vpHomogeneousMatrix cdMc(pv);
    vpFeatureTranslation t(vpFeatureTranslation::cdMc), td(vpFeatureTranslation::cdMc);
    vpFeatureThetaU tu(vpFeatureThetaU::cdRc), tud(vpFeatureThetaU::cdRc);
    t.buildFrom(cdMc);
    tu.buildFrom(cdMc);
    vpServo task;
    task.setServo(vpServo::EYEINHAND_CAMERA);
    task.setInteractionMatrixType(vpServo::CURRENT);
    task.setLambda(lambda);
    task.addFeature(t, td);
    task.addFeature(tu, tud);
    vpColVector v = task.computeControlLaw();
    vpMatrix L = task.getInteractionMatrix();
    vpPoseVector used(cdMc);
    std::printf("    {");
    print_vector("cdMc", vpColVector(used));
    std::printf(", ");
    print_vector("s", task.getError());
    std::printf(", \"L\": [");
    for (unsigned i = 0; i < L.getRows(); ++i) {
      std::printf("%s[", i ? ", " : "");
      for (unsigned j = 0; j < L.getCols(); ++j) std::printf("%s%.17g", j ? ", " : "", L[i][j]);
      std::printf("]");
    }
    std::printf("], ");
    print_vector("twist", v);
    std::printf("}%s\n", k + 1 < n ? "," : "");
  }
  std::printf("  ]\n}\n");
  return 0;
}
