// Refusals of hostile or degenerate arguments: a Status, never an assert or a silent NaN.
#include <gtest/gtest.h>
