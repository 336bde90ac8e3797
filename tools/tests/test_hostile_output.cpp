// Outputs `magarray` must never clobber or leave behind: special files, links, inputs, signals.
#include "cli_util.hpp"
