#include "workers.hpp"

#include <sched.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <climits>
#include <condition_variable>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <mutex>
#include <system_error>
#include <thread>
#include <vector>

namespace sneroadseg {
namespace {

// The process that loaded the module; any other pid is a forked child.
const pid_t kLoadPid = getpid();

// A positive integer at the start of an environment variable, else 0.
int env_threads(const char* name) {
  const char* s = std::getenv(name);
  if (!s || !*s) return 0;
  errno = 0;
  char* end = nullptr;
  const long v = std::strtol(s, &end, 10);
  if (errno || end == s || v <= 0) return 0;
  return static_cast<int>(std::min<long>(v, kMaxThreads));
}

int affinity_cpus() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n > 0) return n;
  }
  const unsigned hw = std::thread::hardware_concurrency();
  return hw > 0 ? static_cast<int>(hw) : 1;
}

using Job = std::function<void(int, int)>;

long long now_ns(clockid_t clock) {
  timespec t{};
  clock_gettime(clock, &t);
  return static_cast<long long>(t.tv_sec) * 1000000000LL + t.tv_nsec;
}

// A helper that has been off its CPU for this long since it joined a call
// shares its core with another busy thread: it claims no more jobs of that
// call. The caller waits for a job a helper has claimed, so a helper that is
// descheduled while it holds one costs a whole time slice of the other
// thread; this keeps that to at most one job per call.
constexpr long long kLostNs = 200000;

// After kStrikes calls in a row in which the helpers cost more than they
// saved (the call took longer than its jobs would have taken the caller
// alone, at the pace its own jobs took in CPU time), calls run on the caller
// alone for this long, then try the helpers again. CPU time, because a woken
// helper may be run on the caller's own CPU and keep the caller waiting off
// it.
// On a machine whose other cores are busy this keeps the calls from paying
// for helpers again and again; one call in every ~100 ms finds out whether
// the cores are free again.
constexpr long long kCooldownNs = 100000000;

// Two, not one: on a busy machine nearly every call is such a call, while on
// a quiet one a single call now and then is (the host took the helper's core
// for a moment), and resting after each of those made a kernel of several
// passes (inverse_depth_fit) in a loop of calls 6 % slower in the median and
// 10 % at the 90th percentile.
constexpr int kStrikes = 2;

// SNEROADSEG_HELPERS_ALWAYS=1 turns both rules off (helpers keep taking jobs
// and are never rested), so that tests exercise the shared jobs even on a
// loaded machine.
bool helpers_always() {
  static const bool on = [] {
    const char* s = std::getenv("SNEROADSEG_HELPERS_ALWAYS");
    return s && *s && std::strcmp(s, "0") != 0;
  }();
  return on;
}

class Pool {
 public:
  // One pool per process. A forked child finds its parent's pool, whose
  // helpers did not survive the fork and whose locks may have been held at
  // that moment: it leaves that one untouched (leaked) and makes its own.
  static Pool& get() {
    static std::atomic<Pool*> current{nullptr};
    Pool* p = current.load(std::memory_order_acquire);
    const pid_t me = getpid();
    if (p && p->pid_ == me) return *p;
    Pool* fresh = new Pool;
    if (current.compare_exchange_strong(p, fresh, std::memory_order_acq_rel)) return *fresh;
    delete fresh;  // another thread of this process installed one first (p is now it)
    return *p;
  }

  // False (nothing run) when another call is sharing the helpers right now,
  // or while helpers have lately cost more than they saved.
  bool run(int n, int helpers, const Job& job) {
    if (now_ns(CLOCK_MONOTONIC) < cooldown_until_.load(std::memory_order_relaxed)) return false;
    std::unique_lock<std::mutex> one(run_mu_, std::try_to_lock);
    if (!one.owns_lock()) return false;
    {
      std::lock_guard<std::mutex> lk(mu_);
      grow(helpers);
      job_ = &job;
      n_ = n;
      wanted_ = std::min(helpers, started_);
      joined_ = 0;
      next_.store(0);
      ++generation_;
    }
    cv_.notify_all();
    const long long t0 = now_ns(CLOCK_MONOTONIC), c0 = now_ns(CLOCK_THREAD_CPUTIME_ID);
    const int mine = work(job, n, 0);
    const long long c1 = now_ns(CLOCK_THREAD_CPUTIME_ID);
    {
      std::lock_guard<std::mutex> lk(mu_);
      job_ = nullptr;  // no helper joins from now on
    }
    // Only helpers that have claimed a job are waited for; a short job
    // finishes soon, so spinning (with pauses) costs less than sleeping.
    for (int spins = 0; busy_.load(std::memory_order_acquire) > 0; ++spins) {
      if (spins < 256) {
#if defined(__x86_64__)
        __builtin_ia32_pause();
#endif
      } else {
        std::this_thread::yield();
      }
    }
    // Whether the helpers saved time: the call against all its jobs at the
    // caller's CPU pace. Only a speed decision; no result depends on it.
    const long long t2 = now_ns(CLOCK_MONOTONIC);
    const double alone = static_cast<double>(c1 - c0) / std::max(mine, 1) * n;
    if (n > mine && !helpers_always()) {
      if (static_cast<double>(t2 - t0) <= alone) {
        strikes_ = 0;
      } else if (++strikes_ >= kStrikes) {
        strikes_ = 0;
        cooldown_until_.store(t2 + kCooldownNs, std::memory_order_relaxed);
      }
    }
    std::exception_ptr error;
    {
      std::lock_guard<std::mutex> lk(mu_);
      std::swap(error, error_);
    }
    if (error) std::rethrow_exception(error);
    return true;
  }

 private:
  const pid_t pid_ = getpid();
  std::mutex run_mu_, mu_;
  std::condition_variable cv_;
  const Job* job_ = nullptr;
  int n_ = 0, wanted_ = 0, started_ = 0, joined_ = 0;
  unsigned long generation_ = 0;
  std::atomic<int> next_{0}, busy_{0};
  std::atomic<long long> cooldown_until_{0};
  int strikes_ = 0;  // consecutive calls the helpers made slower (under run_mu_)
  std::exception_ptr error_;

  // Claims and runs jobs until none is left. An exception stops the claiming
  // (the jobs not started are skipped) and is kept for run() to rethrow.
  // Returns how many jobs this thread ran.
  int work(const Job& job, int n, int worker) {
    int ran = 0;
    const long long wall0 = worker ? now_ns(CLOCK_MONOTONIC) : 0;
    const long long cpu0 = worker ? now_ns(CLOCK_THREAD_CPUTIME_ID) : 0;
    try {
      for (int k; (k = next_.fetch_add(1)) < n;) {
        job(k, worker);
        ++ran;
        if (worker && (now_ns(CLOCK_MONOTONIC) - wall0) - (now_ns(CLOCK_THREAD_CPUTIME_ID) - cpu0) > kLostNs &&
            !helpers_always())
          break;
      }
    } catch (...) {
      next_.store(n);
      std::lock_guard<std::mutex> lk(mu_);
      if (!error_) error_ = std::current_exception();
    }
    return ran;
  }

  void grow(int helpers) {
    try {
      for (; started_ < std::min(helpers, kMaxThreads - 1); ++started_)
        std::thread([this] { loop(); }).detach();
    } catch (const std::system_error&) {
      // No more threads to be had: share with those running.
    }
  }

  void loop() {
    unsigned long seen = 0;
    for (;;) {
      std::unique_lock<std::mutex> lk(mu_);
      cv_.wait(lk, [&] { return job_ != nullptr && generation_ != seen; });
      seen = generation_;
      if (wanted_ <= 0) continue;  // enough helpers joined this one
      --wanted_;
      const int worker = ++joined_;
      const Job* job = job_;
      const int n = n_;
      // Counted busy under the lock, so run() cannot miss a helper that
      // joined before it closed the call.
      busy_.fetch_add(1, std::memory_order_acq_rel);
      lk.unlock();
      work(*job, n, worker);
      busy_.fetch_sub(1, std::memory_order_acq_rel);
    }
  }
};

}  // namespace

int default_threads() {
  if (const int n = env_threads("SNEROADSEG_NUM_THREADS")) return n;
  if (const int n = env_threads("OMP_NUM_THREADS")) return n;
  if (getpid() != kLoadPid) return 1;
  return std::min(affinity_cpus(), kMaxDefaultThreads);
}

int resolve_threads(int num_threads) {
  return num_threads > 0 ? std::min(num_threads, kMaxThreads) : default_threads();
}

int threads_for(int num_threads, double work_ms) {
  if (num_threads > 0) return std::min(num_threads, kMaxThreads);
  const double worth = work_ms / kMinShareMs;
  const int cap = worth >= kMaxThreads ? kMaxThreads : std::max(1, static_cast<int>(worth));
  return std::min(default_threads(), cap);
}

int share_width(int n, int num_threads) {
  return std::max(1, std::min(resolve_threads(num_threads), n));
}

void share_jobs(int n, int num_threads, const Job& job) {
  if (n <= 0) return;
  const int helpers = share_width(n, num_threads) - 1;
  // Alone, or while another thread's call has the helpers: all on this thread.
  if (helpers <= 0 || !Pool::get().run(n, helpers, job))
    for (int k = 0; k < n; ++k) job(k, 0);
}

void share_jobs(int n, int num_threads, const std::function<void(int)>& job) {
  share_jobs(n, num_threads, Job([&job](int k, int) { job(k); }));
}

}  // namespace sneroadseg
