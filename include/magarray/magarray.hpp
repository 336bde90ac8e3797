// Umbrella header: everything in magarray that needs only Eigen.
#pragma once

#include <magarray/akf.hpp>
#include <magarray/alignment.hpp>
#include <magarray/alignment_crlb.hpp>
#include <magarray/array_health.hpp>
#include <magarray/array_model.hpp>
#include <magarray/axes.hpp>
#include <magarray/calibrate.hpp>
#include <magarray/config.hpp>
#include <magarray/consistent.hpp>
#include <magarray/crlb.hpp>
#include <magarray/ellipsoid.hpp>
#include <magarray/excitation.hpp>
#include <magarray/factorization.hpp>
#include <magarray/heading.hpp>
#include <magarray/metrics.hpp>
#include <magarray/static_detector.hpp>
#include <magarray/status.hpp>
#include <magarray/types.hpp>
