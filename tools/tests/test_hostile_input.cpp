// Hostile and damaged input to `magarray`: exit code, first line of the message, files untouched.
#include "cli_util.hpp"
