/*
 * Work queues, work items and scheduled work items on the stand-in's lock-step scheduler. Follows
 * PX4 main's platforms/common/px4_work_queue/WorkQueue.cpp@014866564299bf6818138f8591403a208571f100
 * (Run: pop the queued items in order, run each with the queue unlocked),
 * WorkItem.cpp@f929353e779a41434625a877d1a9d200f5c16272, ScheduledWorkItem.cpp@1357b10ee3395d741ab928435adddac7be0f060f
 * (the schedule is an hrt callout calling ScheduleNow) and WorkQueueManager.cpp@42f4e1ea849dd4175b1ed45c3326ac37b5f59e19
 * (one thread per configuration, priority sched_get_priority_max(SCHED_FIFO) + relative_priority).
 * Differences: threads are created in place (no manager task) and kept until reset (PX4 stops a
 * queue when its last item detaches). Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "work_queue"
#endif

#include "internal.hpp"

#include <px4_platform_common/log.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <px4_platform_common/px4_work_queue/WorkItem.hpp>
#include <px4_platform_common/px4_work_queue/WorkQueue.hpp>
#include <px4_platform_common/px4_work_queue/WorkQueueManager.hpp>
#include <sim/px4_standin_sim.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <deque>

#include <time.h>

using namespace px4_standin;

namespace px4
{

/* all fields guarded by rt().mtx */
struct WorkQueue::Impl {
	std::deque<WorkItem *> q;       // queued items, in order
	std::vector<WorkItem *> items;  // attached items
	bool should_exit{false};
	WorkItem *current{nullptr};     // the item inside Run(); cleared when it is deleted from within
	SimThread *thread{nullptr};
};

WorkQueue::WorkQueue(const wq_config_t &config) :
	_config(config),
	_impl(new Impl())
{
}

WorkQueue::~WorkQueue()
{
	delete _impl;
}

bool WorkQueue::Attach(WorkItem *item)
{
	std::lock_guard<std::mutex> lg(rt().mtx);

	if (_impl->should_exit) {
		return false;
	}

	_impl->items.push_back(item);
	return true;
}

void WorkQueue::Detach(WorkItem *item)
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);
	SimThread *me = self();

	// another thread is inside this item's Run(): wait until it has returned (unless that thread
	// was parked by a reset: it never returns)
	while (_impl->current == item && (me == nullptr || me != _impl->thread)
	       && _impl->thread != nullptr && _impl->thread->state != ThreadState::Parked) {
		if (me != nullptr) {
			me->wait_obj = item;
			block_self(lk, ThreadState::WaitItem);
			lk.unlock();
			wave_barrier();
			lk.lock();

		} else {
			lk.unlock(); // the driver: let the simulation go on until the run finishes

			if (px4_standin_advance_to(r.now.load() + 1000) != 0) {
				struct timespec ts {0, 1000000};
				nanosleep(&ts, nullptr);
			}

			lk.lock();
		}
	}

	if (_impl->current == item) {
		_impl->current = nullptr; // deleted from within its own Run(): the loop must not touch it
	}

	_impl->q.erase(std::remove(_impl->q.begin(), _impl->q.end(), item), _impl->q.end());
	_impl->items.erase(std::remove(_impl->items.begin(), _impl->items.end(), item), _impl->items.end());
}

void WorkQueue::Add(WorkItem *item)
{
	std::lock_guard<std::mutex> lg(rt().mtx);

	if (_impl->should_exit) {
		return;
	}

	// an item already queued is not queued again (PX4's IntrusiveQueue::push)
	if (std::find(_impl->q.begin(), _impl->q.end(), item) == _impl->q.end()) {
		_impl->q.push_back(item);
	}

	if (_impl->thread != nullptr && _impl->thread->state == ThreadState::WaitWork) {
		make_runnable(_impl->thread);
	}
}

void WorkQueue::Remove(WorkItem *item)
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	_impl->q.erase(std::remove(_impl->q.begin(), _impl->q.end(), item), _impl->q.end());
}

void WorkQueue::Clear()
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	_impl->q.clear();
}

void WorkQueue::Run()
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	for (;;) {
		while (_impl->q.empty() && !_impl->should_exit) {
			block_self(lk, ThreadState::WaitWork);
		}

		if (_impl->should_exit) {
			break;
		}

		WorkItem *work = _impl->q.front();
		_impl->q.pop_front();
		_impl->current = work;
		work->_run_in_progress.store(true);

		lk.unlock(); // unlocked to run (the item may queue itself again)
		wave_barrier();
		work->RunPreamble();
		work->Run();
		lk.lock();

		if (_impl->current == work) {
			work->_run_in_progress.store(false);
		}

		_impl->current = nullptr;
		wake_waiters(ThreadState::WaitItem, work);
	}
}

void WorkQueue::request_stop()
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	_impl->should_exit = true;

	if (_impl->thread != nullptr) {
		make_runnable(_impl->thread);
	}
}

void WorkQueue::print_status(bool last)
{
	std::vector<const char *> names;
	{
		std::lock_guard<std::mutex> lg(rt().mtx);

		for (WorkItem *item : _impl->items) {
			names.push_back(item->ItemName());
		}
	}
	PX4_INFO_RAW("%-16s\n", get_name());

	for (size_t i = 0; i < names.size(); ++i) {
		PX4_INFO_RAW("%s%s%2d) %s\n", last ? "    " : "|   ", (i + 1 < names.size()) ? "|__" : "\\__",
			     static_cast<int>(i + 1), names[i]);
	}
}

WorkQueue *WorkQueueFindOrCreate(const wq_config_t &new_wq)
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	for (WorkQueue *wq : r.wqs) {
		if (strcmp(wq->get_name(), new_wq.name) == 0) {
			return wq;
		}
	}

	WorkQueue *wq = new WorkQueue(new_wq);
	const int priority = sched_get_priority_max(SCHED_FIFO) + new_wq.relative_priority;
	wq->_impl->thread = start_work_queue_thread(lk, wq, new_wq.name, priority);

	if (wq->_impl->thread == nullptr) {
		delete wq;
		return nullptr;
	}

	r.wqs.push_back(wq);
	return wq;
}

int WorkQueueManagerStart()
{
	return PX4_OK;
}

int WorkQueueManagerStop()
{
	work_queues_reset();
	return PX4_OK;
}

int WorkQueueManagerStatus()
{
	std::vector<WorkQueue *> wqs;
	{
		std::lock_guard<std::mutex> lg(rt().mtx);
		wqs = rt().wqs;
	}
	PX4_INFO_RAW("\nWork Queue: %-2zu threads\n", wqs.size());

	for (size_t i = 0; i < wqs.size(); ++i) {
		wqs[i]->print_status(i + 1 == wqs.size());
	}

	return PX4_OK;
}

/* ---- WorkItem ---------------------------------------------------------------------------------- */

WorkItem::WorkItem(const char *name, const wq_config_t &config) :
	_item_name(name)
{
	if (!Init(config)) {
		PX4_ERR("init failed");
	}
}

WorkItem::WorkItem(const char *name, const WorkItem &work_item) :
	_item_name(name)
{
	WorkQueue *wq = work_item._wq;

	if ((wq != nullptr) && wq->Attach(this)) {
		_wq = wq;
	}
}

WorkItem::~WorkItem()
{
	Deinit();
}

bool WorkItem::Init(const wq_config_t &config)
{
	// clear any existing first
	Deinit();

	WorkQueue *wq = WorkQueueFindOrCreate(config);

	if ((wq != nullptr) && wq->Attach(this)) {
		_wq = wq;
		_time_first_run = 0;
		return true;
	}

	PX4_ERR("%s not available", config.name);
	return false;
}

void WorkItem::Deinit()
{
	if (_wq != nullptr) {
		// prevent additional insertions, then remove queued work (waits for a run in progress)
		WorkQueue *wq_temp = _wq;
		_wq = nullptr;
		wq_temp->Remove(this);
		wq_temp->Detach(this);
	}
}

void WorkItem::ScheduleClear()
{
	if (_wq != nullptr) {
		_wq->Remove(this);
	}
}

float WorkItem::elapsed_time() const
{
	return static_cast<float>(hrt_elapsed_time(&_time_first_run)) / 1e6f;
}

float WorkItem::average_rate() const
{
	const float rate = static_cast<float>(_run_count) / elapsed_time();

	if ((_run_count > 1) && PX4_ISFINITE(rate)) {
		return rate;
	}

	return 0.f;
}

float WorkItem::average_interval() const
{
	const float rate = average_rate();
	const float interval = 1e6f / rate;

	if ((rate > FLT_EPSILON) && PX4_ISFINITE(interval)) {
		return roundf(interval);
	}

	return 0.f;
}

/* ---- ScheduledWorkItem ------------------------------------------------------------------------- */

ScheduledWorkItem::~ScheduledWorkItem()
{
	hrt_cancel(&_call);
}

void ScheduledWorkItem::schedule_trampoline(void *arg)
{
	ScheduledWorkItem *dev = static_cast<ScheduledWorkItem *>(arg);
	dev->ScheduleNow();
}

void ScheduledWorkItem::ScheduleDelayed(uint32_t delay_us)
{
	hrt_call_after(&_call, delay_us, &ScheduledWorkItem::schedule_trampoline, this);
}

void ScheduledWorkItem::ScheduleOnInterval(uint32_t interval_us, uint32_t delay_us)
{
	hrt_call_every(&_call, delay_us, interval_us, &ScheduledWorkItem::schedule_trampoline, this);
}

void ScheduledWorkItem::ScheduleClear()
{
	// first clear any scheduled hrt call, then remove the item from the runnable queue
	hrt_cancel(&_call);
	WorkItem::ScheduleClear();
}

} // namespace px4

namespace px4_standin
{

void work_queues_reset()
{
	Runtime &r = rt();
	std::vector<px4::WorkQueue *> wqs;
	{
		std::lock_guard<std::mutex> lg(r.mtx);
		wqs = r.wqs;
		r.calls.clear(); // no callout may schedule an item while the queues stop
	}

	for (px4::WorkQueue *wq : wqs) {
		wq->request_stop();
	}

	if (self() == nullptr) {
		px4_standin_advance_to(r.now.load()); // the threads see should_exit and return
	}

	std::lock_guard<std::mutex> lg(r.mtx);

	for (SimThread *t : r.threads) {
		if (t->kind == ThreadKind::WorkQueue && t->state != ThreadState::Finished) {
			t->killed = true; // blocked inside an item's Run(): never runs again
			t->state = ThreadState::Parked;
		}
	}

	r.old_wqs.insert(r.old_wqs.end(), r.wqs.begin(), r.wqs.end()); // stale items may still point at them
	r.wqs.clear();
}

} // namespace px4_standin
