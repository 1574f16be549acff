#include "workers.hpp"

#include <algorithm>
#include <atomic>
#include <exception>
#include <system_error>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include <unistd.h>

namespace sneroadseg {
namespace {

class Pool {
 public:
  static Pool& get() {
    // Never destroyed: the detached helpers wait on it until the process ends.
    static Pool* pool = new Pool;
    return *pool;
  }

  // False (nothing run) when another call is sharing the helpers right now,
  // or in a child process forked after the helpers started: it has none of
  // them, and its copies of the locks may have been taken at the fork.
  bool run(int n, int helpers, const std::function<void(int)>& job) {
    if (getpid() != pid_) return false;
    std::unique_lock<std::mutex> one(run_mu_, std::try_to_lock);
    if (!one.owns_lock()) return false;
    {
      std::lock_guard<std::mutex> lk(mu_);
      grow(helpers);
      job_ = &job;
      n_ = n;
      wanted_ = helpers;
      next_.store(0);
      ++generation_;
    }
    cv_.notify_all();
    work(job, n);
    {
      std::lock_guard<std::mutex> lk(mu_);
      job_ = nullptr;  // no helper joins from now on
    }
    while (busy_.load(std::memory_order_acquire) > 0) std::this_thread::yield();
    // The first exception of any job, thrown here once no job is running.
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
  const std::function<void(int)>* job_ = nullptr;
  int n_ = 0, wanted_ = 0, started_ = 0;
  unsigned long generation_ = 0;
  std::atomic<int> next_{0}, busy_{0};
  std::exception_ptr error_;

  // Claims and runs jobs until none is left. An exception stops the claiming
  // (the jobs not started are skipped) and is kept for run() to rethrow.
  void work(const std::function<void(int)>& job, int n) {
    try {
      for (int k; (k = next_.fetch_add(1)) < n;) job(k);
    } catch (...) {
      next_.store(n);
      std::lock_guard<std::mutex> lk(mu_);
      if (!error_) error_ = std::current_exception();
    }
  }

  void grow(int helpers) {
    try {
      for (; started_ < std::min(helpers, 64); ++started_) std::thread([this] { loop(); }).detach();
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
      const std::function<void(int)>* job = job_;
      const int n = n_;
      busy_.fetch_add(1, std::memory_order_acq_rel);
      lk.unlock();
      work(*job, n);
      busy_.fetch_sub(1, std::memory_order_acq_rel);
    }
  }
};

}  // namespace

void share_jobs(int n, int num_threads, const std::function<void(int)>& job) {
  if (n <= 0) return;
  const int helpers = std::min(num_threads, n) - 1;
  // Alone, or while another thread's call has the helpers: all on this thread.
  if (helpers <= 0 || !Pool::get().run(n, helpers, job))
    for (int k = 0; k < n; ++k) job(k);
}

}  // namespace sneroadseg
