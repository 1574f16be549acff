// The one threading model of every C++ kernel: work sharing that never waits
// for a thread to start. On a virtual machine a CPU that has been idle can
// take milliseconds to run a woken thread, and with another process busy on
// a core a thread there gets only part of it; a team that waits for every
// member at a closing barrier (OpenMP's) then runs at the pace of its slowest
// member. Here the caller works through the jobs itself and helper threads
// take jobs only if they are running in time; the caller waits only for jobs
// a helper has already started, so jobs are kept short (a few hundred
// microseconds at most).
//
// Determinism: a kernel cuts its work into a fixed list of jobs that depends
// on the input's shape only, never on the thread count, and no job's result
// depends on which thread ran it or when. Reductions are integer (order-free)
// or summed afterwards in job order.
//
// Sharing: the helpers are process-wide. While one call uses them, a call
// from another thread runs all its jobs on its own thread, so several Python
// threads never start more than one set of helpers between them. A process
// made by fork() (multiprocessing, DataLoader workers) gets no helpers it has
// not started itself, and its default thread count is 1: several worker
// processes on a machine with few cores would otherwise each start a full
// set of helpers.
#pragma once
#include <functional>

namespace sneroadseg {

// The thread count a kernel uses for num_threads = 0: SNEROADSEG_NUM_THREADS
// if set to a positive integer, else OMP_NUM_THREADS (its first number), else
// the CPUs this process may run on (its affinity mask), at most
// kMaxDefaultThreads; 1 in a process forked after the module was loaded
// unless one of the two variables is set.
constexpr int kMaxDefaultThreads = 8;
int default_threads();

// num_threads > 0 as given (at most kMaxThreads), 0: default_threads().
constexpr int kMaxThreads = 64;
int resolve_threads(int num_threads);

// The thread count for a call whose whole work takes about work_ms on one
// thread: num_threads if > 0, else default_threads() but no more than one
// thread per kMinShareMs of work. Waking a helper, and the chance that a
// helper on a core shared with another process is descheduled while it
// holds a job (the caller then waits a time slice for it), cost about a
// millisecond; below a few milliseconds of work per thread that outweighs
// the gain, on a quiet machine too (short kernels here are memory-bound).
// The estimate is only a speed decision: no result depends on it.
constexpr double kMinShareMs = 3.0;
int threads_for(int num_threads, double work_ms);

// Runs job(k) exactly once for each k in [0, n), on the calling thread and up
// to num_threads - 1 helpers (num_threads = 0: default_threads()), and
// returns when all have finished. num_threads is an upper bound: after two
// calls in a row whose helpers cost the caller more time than they saved it
// (their cores were busy), calls run on the caller alone for 100 ms. Jobs
// are claimed in order, and a job may wait for one claimed before it (never
// after). Which thread runs a job must not change its result. If a job
// throws, the jobs not yet started are skipped and the first exception is
// rethrown here (a job that others wait for must therefore release them
// before throwing).
void share_jobs(int n, int num_threads, const std::function<void(int)>& job);

// The same, also passing the index of the thread that runs the job: the
// caller is 0, helpers 1 .. share_width(n, num_threads) - 1. One thread runs
// one job at a time, so per-thread accumulators indexed by it need no lock;
// only an order-free reduction of them (integers, min/max) keeps the result
// independent of the thread count.
void share_jobs(int n, int num_threads, const std::function<void(int, int)>& job);

// How many distinct thread indices share_jobs(n, num_threads, ...) may pass.
int share_width(int n, int num_threads);

// [begin, end) of block k when `count` items are cut into blocks of `size`.
struct Block {
  long long begin, end;
};
inline int block_count(long long count, long long size) {
  return static_cast<int>((count + size - 1) / size);
}
inline Block block(int k, long long count, long long size) {
  const long long b = static_cast<long long>(k) * size;
  return {b, b + size < count ? b + size : count};
}

}  // namespace sneroadseg
