// Thread counts and work sharing of every kernel: see workers.hpp. Each
// kernel takes an explicit `num_threads` (0 = default_threads()), so
// concurrent calls from several Python threads never fight over a global
// setting.
#pragma once
#include "workers.hpp"
