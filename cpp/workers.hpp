// Work sharing that never waits for a thread to start. On a virtual machine a
// CPU that has been idle can take milliseconds to run a woken thread, and an
// OpenMP team waits for every member at its closing barrier even when the
// others did all the work. Here the caller works through the jobs itself and
// helper threads take jobs only if they are running in time; the caller
// waits only for jobs a helper has already started.
#pragma once
#include <functional>

namespace sneroadseg {

// Runs job(k) exactly once for each k in [0, n), on the calling thread and up
// to num_threads - 1 helpers (process-wide, started on first use); returns
// when all have finished. Jobs are claimed in order, and a job may wait for
// one claimed before it (never after). Which thread runs a job must not
// change its result. While one call shares the helpers, calls from other
// threads run their jobs on their own thread. If a job throws, the jobs not
// yet started are skipped and the first exception is rethrown here (a job
// that others wait for must therefore release them before throwing).
void share_jobs(int n, int num_threads, const std::function<void(int)>& job);

}  // namespace sneroadseg
