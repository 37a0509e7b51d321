// kf_eigen_check -- run the generated C Kalman filter (sp_kf.c) and an independent Eigen
// implementation of the same filter side by side over a test-vector file, and report the largest
// relative difference of the state estimate x and the covariance P seen over all steps.
//
// Usage: kf_eigen_check VECTOR_FILE TOL_X TOL_P
// Prints: steps=T max_rel_x=<%.3e> max_rel_P=<%.3e> precision=<double|float>
// Exit:   0 both maxima within tolerance, 1 otherwise, 2 bad arguments or malformed file,
//         3 a filter failed on a step (the test vectors are all valid, so that is a bug).
//
// Vector file (whitespace-separated ASCII numbers):
//   nx nu ny T
//   A (nx*nx, row-major)  B (nx*nu, row-major)  x_hover (nx)  u_hover (nu)
//   Q (nx*nx)  R (ny*ny)  P0 (nx*nx)  q_nominal_dt  meas_index (ny ints)  meas_group (ny ints)
//   T records: dt [s]  u (nu)  y (ny)  mask (int, OR of measurement group bits; 0 = predict only)
//
// The Eigen filter works in double from the matrices in the file (host_tests/test_eigen.py writes
// the continuous A, B of its own CasADi linearization, not the generator's) and predicts with the
// exact zero-order hold over each dt, by Eigen's matrix exponential (unsupported/Eigen/
// MatrixFunctions) of Van Loan block matrices; a dt beyond the C's DT_MAX is one exact hold here
// (the C's sub-steps compose to it).  The C filter uses its own compiled-in tables and its own
// sp_kf_real type (double or float).

#include <Eigen/Dense>
#include <unsupported/Eigen/MatrixFunctions>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "sp_kf.h"

namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

// ----------------------------------------------------------------------------------------------
// Vector file reader: every problem is reported by exiting with status 2.

[[noreturn]] void fail_input(const std::string &msg) {
    std::fprintf(stderr, "kf_eigen_check: %s\n", msg.c_str());
    std::exit(2);
}

class Tokens {
  public:
    explicit Tokens(const char *path) : in_(path), path_(path) {
        if (!in_) fail_input("cannot open vector file '" + path_ + "'");
    }

    // Next token as a finite double; `what` names the field in error messages.
    double real(const std::string &what) {
        const std::string tok = next(what);
        errno = 0;
        char *end = nullptr;
        const double v = std::strtod(tok.c_str(), &end);
        if (end == tok.c_str() || *end != '\0' || errno == ERANGE || !std::isfinite(v))
            fail_input(path_ + ": " + what + ": not a finite number: '" + tok + "'");
        return v;
    }

    // Next token as an integer in [lo, hi].
    long integer(const std::string &what, long lo, long hi) {
        const std::string tok = next(what);
        errno = 0;
        char *end = nullptr;
        const long v = std::strtol(tok.c_str(), &end, 10);
        if (end == tok.c_str() || *end != '\0' || errno == ERANGE)
            fail_input(path_ + ": " + what + ": not an integer: '" + tok + "'");
        if (v < lo || v > hi)
            fail_input(path_ + ": " + what + " = " + tok + " out of range [" +
                       std::to_string(lo) + ", " + std::to_string(hi) + "]");
        return v;
    }

    // rows x cols matrix stored row-major in the file.
    MatrixXd matrix(const std::string &what, int rows, int cols) {
        MatrixXd M(rows, cols);
        for (int i = 0; i < rows; ++i)
            for (int j = 0; j < cols; ++j)
                M(i, j) = real(what + "(" + std::to_string(i) + "," + std::to_string(j) + ")");
        return M;
    }

    VectorXd vector(const std::string &what, int n) {
        VectorXd v(n);
        for (int i = 0; i < n; ++i) v(i) = real(what + "[" + std::to_string(i) + "]");
        return v;
    }

    void expect_end() {
        std::string tok;
        if (in_ >> tok) fail_input(path_ + ": unexpected trailing data '" + tok + "'");
    }

  private:
    std::string next(const std::string &what) {
        std::string tok;
        if (!(in_ >> tok)) fail_input(path_ + ": file ends before " + what);
        return tok;
    }

    std::ifstream in_;
    std::string path_;
};

// ----------------------------------------------------------------------------------------------
// Model and filter configuration, as read from the file.

struct Model {
    int nx = 0, nu = 0, ny = 0;
    MatrixXd A;                 // nx x nx, continuous-time state matrix [1/s]
    MatrixXd B;                 // nx x nu, input matrix
    VectorXd x_hover;           // nx, linearization state
    VectorXd u_hover;           // nu, linearization command
    MatrixXd Q;                 // nx x nx, process noise per nominal step q_nominal_dt (Qc = Q / q_nominal_dt)
    MatrixXd R;                 // ny x ny, measurement noise
    MatrixXd P0;                // nx x nx, initial covariance
    double q_nominal_dt = 0.0;  // [s]
    std::vector<int> meas_index;  // ny: state index measured by each row of y
    std::vector<long> meas_group; // ny: group bit of each row of y
};

struct Step {
    double dt;              // [s]
    VectorXd u;             // nu, command over the interval
    VectorXd y;             // ny, measurement at the end of the interval
    unsigned int mask;      // measurement groups present
};

// ----------------------------------------------------------------------------------------------
// The Eigen reference filter (double precision throughout).

class EigenKf {
  public:
    explicit EigenKf(const Model &m) : m_(m), x_(m.x_hover), P_(m.P0) {}

    // One step; returns false if the innovation covariance is not positive definite.
    bool step(const Step &s) {
        const int nx = m_.nx;
        const MatrixXd I = MatrixXd::Identity(nx, nx);

        // Predict: exact zero-order hold over dt.
        //   exp([[A, I, B], [0, 0, 0], [0, 0, 0]] dt) = [[Ad, Phi1, Phi1 B], [0, I, 0], [0, 0, I]],
        //   Phi1 = int_0^dt exp(A s) ds, Ad - I = A Phi1 (accurate for small dt);
        //   exp([[-A, Qc], [0, A^T]] dt) = [[., F12], [0, F22]], Qd = F22^T F12 (Van Loan),
        //   Qc = Q / q_nominal_dt.
        const int nu = m_.nu;
        MatrixXd M = MatrixXd::Zero(2 * nx + nu, 2 * nx + nu);
        M.topLeftCorner(nx, nx) = m_.A;
        M.block(0, nx, nx, nx) = I;
        M.block(0, 2 * nx, nx, nu) = m_.B;
        const MatrixXd E = (M * s.dt).exp();
        const MatrixXd D = m_.A * E.block(0, nx, nx, nx);
        const MatrixXd Bd = E.block(0, 2 * nx, nx, nu);
        MatrixXd V = MatrixXd::Zero(2 * nx, 2 * nx);
        V.topLeftCorner(nx, nx) = -m_.A;
        V.topRightCorner(nx, nx) = m_.Q / m_.q_nominal_dt;
        V.bottomRightCorner(nx, nx) = m_.A.transpose();
        const MatrixXd F = (V * s.dt).exp();
        const MatrixXd Qd = F.bottomRightCorner(nx, nx).transpose() * F.topRightCorner(nx, nx);
        const VectorXd dx = x_ - m_.x_hover;
        const VectorXd du = s.u - m_.u_hover;
        const VectorXd xp = x_ + (D * dx + Bd * du);
        const MatrixXd Ad = I + D;
        MatrixXd Pp = Ad * P_ * Ad.transpose() + 0.5 * (Qd + Qd.transpose());
        Pp = 0.5 * (Pp + Pp.transpose()).eval();

        // Rows of y present in this step.
        std::vector<int> rows;
        for (int j = 0; j < m_.ny; ++j)
            if ((s.mask & static_cast<unsigned long>(m_.meas_group[j])) != 0) rows.push_back(j);
        if (rows.empty()) {
            x_ = xp;
            P_ = Pp;
            return true;
        }

        // H (m x nx) selects the measured states; R_H (m x m), y_H (m) are the present parts.
        const int mrows = static_cast<int>(rows.size());
        MatrixXd H = MatrixXd::Zero(mrows, nx);
        MatrixXd RH(mrows, mrows);
        VectorXd yH(mrows);
        for (int a = 0; a < mrows; ++a) {
            H(a, m_.meas_index[rows[a]]) = 1.0;
            yH(a) = s.y(rows[a]);
            for (int b = 0; b < mrows; ++b) RH(a, b) = m_.R(rows[a], rows[b]);
        }

        // Update: K = P- H^T S^-1, computed as (S^-1 H P-)^T since S and P- are symmetric.
        const MatrixXd S = H * Pp * H.transpose() + RH;
        const Eigen::LLT<MatrixXd> llt(S);
        if (llt.info() != Eigen::Success) return false;
        const MatrixXd K = llt.solve(H * Pp).transpose();  // nx x m
        x_ = xp + K * (yH - H * xp);
        const MatrixXd IKH = I - K * H;
        const MatrixXd P = IKH * Pp * IKH.transpose() + K * RH * K.transpose();  // Joseph form
        P_ = 0.5 * (P + P.transpose());
        return true;
    }

    const VectorXd &x() const { return x_; }
    const MatrixXd &P() const { return P_; }

  private:
    const Model &m_;
    VectorXd x_;  // nx, state estimate
    MatrixXd P_;  // nx x nx, covariance
};

Model read_model(Tokens &t, long &steps) {
    Model m;
    // The dimensions must be those the C filter was generated with.
    const auto dim = [&t](const char *name, int expected) {
        const long v = t.integer(name, 0, 1000000L);
        if (v != expected)
            fail_input(std::string(name) + " = " + std::to_string(v) + " but the generated filter has " +
                       name + " = " + std::to_string(expected));
        return expected;
    };
    m.nx = dim("nx", SP_KF_NX);
    m.nu = dim("nu", SP_KF_NU);
    m.ny = dim("ny", SP_KF_NY);
    steps = t.integer("T", 0, 100000000L);
    m.A = t.matrix("A", m.nx, m.nx);
    m.B = t.matrix("B", m.nx, m.nu);
    m.x_hover = t.vector("x_hover", m.nx);
    m.u_hover = t.vector("u_hover", m.nu);
    m.Q = t.matrix("Q", m.nx, m.nx);
    m.R = t.matrix("R", m.ny, m.ny);
    m.P0 = t.matrix("P0", m.nx, m.nx);
    m.q_nominal_dt = t.real("q_nominal_dt");
    if (!(m.q_nominal_dt > 0.0)) fail_input("q_nominal_dt must be > 0");
    for (int j = 0; j < m.ny; ++j)
        m.meas_index.push_back(static_cast<int>(
            t.integer("meas_index[" + std::to_string(j) + "]", 0, m.nx - 1)));
    for (int j = 0; j < m.ny; ++j)
        m.meas_group.push_back(t.integer("meas_group[" + std::to_string(j) + "]", 1, 0x7fffffffL));
    return m;
}

Step read_step(Tokens &t, const Model &m, long k) {
    const std::string at = "step " + std::to_string(k) + " ";
    Step s;
    s.dt = t.real(at + "dt");
    s.u = t.vector(at + "u", m.nu);
    s.y = t.vector(at + "y", m.ny);
    s.mask = static_cast<unsigned int>(t.integer(at + "mask", 0, 0x7fffffffL));
    return s;
}

// Parse a non-negative finite tolerance from the command line.
double parse_tol(const char *arg, const char *name) {
    char *end = nullptr;
    const double v = std::strtod(arg, &end);
    if (end == arg || *end != '\0' || !std::isfinite(v) || v < 0.0)
        fail_input(std::string("bad ") + name + " '" + arg + "' (need a finite number >= 0)");
    return v;
}

// |c - e|, with any NaN/Inf (which std::max would silently drop) mapped to +Inf.
double abs_diff(sp_kf_real c, double e) {
    const double d = std::fabs(static_cast<double>(c) - e);
    return std::isfinite(d) ? d : HUGE_VAL;
}

}  // namespace

int main(int argc, char **argv) {
    if (argc != 4) fail_input("usage: kf_eigen_check VECTOR_FILE TOL_X TOL_P");
    const double tol_x = parse_tol(argv[2], "TOL_X");
    const double tol_P = parse_tol(argv[3], "TOL_P");

    // Read the whole file first, so a malformed file never produces a partial result.
    Tokens tok(argv[1]);
    long steps = 0;
    const Model model = read_model(tok, steps);
    std::vector<Step> records;
    records.reserve(static_cast<size_t>(steps));
    for (long k = 0; k < steps; ++k) records.push_back(read_step(tok, model, k));
    tok.expect_end();

    const int nx = model.nx;
    EigenKf ref(model);
    sp_kf_state cs;
    sp_kf_workspace cw;
    if (sp_kf_init(&cs, nullptr) != SP_KF_OK) {
        std::fprintf(stderr, "kf_eigen_check: sp_kf_init failed\n");
        return 3;
    }

    double max_rel_x = 0.0, max_rel_P = 0.0;
    for (long k = 0; k < steps; ++k) {
        const Step &s = records[static_cast<size_t>(k)];

        // C filter, fed in its own precision.
        sp_kf_real u[SP_KF_NU], y[SP_KF_NY];
        for (int i = 0; i < SP_KF_NU; ++i) u[i] = static_cast<sp_kf_real>(s.u(i));
        for (int i = 0; i < SP_KF_NY; ++i) y[i] = static_cast<sp_kf_real>(s.y(i));
        const int st = sp_kf_step(&cs, &cw, static_cast<sp_kf_real>(s.dt), u, y, s.mask);
        if (st != SP_KF_OK) {
            std::fprintf(stderr, "kf_eigen_check: step %ld: sp_kf_step returned status %d\n", k, st);
            return 3;
        }

        // Eigen reference filter.
        if (!ref.step(s)) {
            std::fprintf(stderr, "kf_eigen_check: step %ld: Eigen filter: S not positive definite\n", k);
            return 3;
        }

        // Relative differences, scaled by the reference magnitude (at least 1).
        const VectorXd &xe = ref.x();
        const MatrixXd &Pe = ref.P();
        double dx = 0.0, dP = 0.0;
        for (int i = 0; i < nx; ++i) {
            dx = std::max(dx, abs_diff(cs.x[i], xe(i)));
            for (int j = 0; j < nx; ++j) dP = std::max(dP, abs_diff(cs.P[i * nx + j], Pe(i, j)));
        }
        max_rel_x = std::max(max_rel_x, dx / std::max(1.0, xe.cwiseAbs().maxCoeff()));
        // P is relative to its own largest entry (its scale is set by Q and R, ~1e-4 by default)
        max_rel_P = std::max(max_rel_P, dP / std::max(1e-30, Pe.cwiseAbs().maxCoeff()));
    }

    std::printf("steps=%ld max_rel_x=%.3e max_rel_P=%.3e precision=%s\n", steps, max_rel_x,
                max_rel_P, sizeof(sp_kf_real) == sizeof(double) ? "double" : "float");
    return (max_rel_x <= tol_x && max_rel_P <= tol_P) ? 0 : 1;
}
