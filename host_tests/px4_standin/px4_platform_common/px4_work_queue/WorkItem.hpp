/*
 * px4_platform_common/px4_work_queue/WorkItem.hpp as PX4 main declares it
 * (platforms/common/include/px4_platform_common/px4_work_queue/WorkItem.hpp@000f5fdbbef9c88ea7acf446136fdbe213b5fc5f),
 * without print_run_status and the intrusive list bases (the stand-in's work queue keeps its own
 * lists). Deinit() (from the destructor) removes the item from its queue; called from another
 * thread while the item runs, it waits until Run() has returned.
 * Written for this project, not PX4 code.
 */
#pragma once

#include "WorkQueueManager.hpp"
#include "WorkQueue.hpp"

#include <px4_platform_common/atomic.h>
#include <px4_platform_common/defines.h>
#include <drivers/drv_hrt.h>
#include <lib/perf/perf_counter.h>

#include <string.h>

namespace px4
{

class WorkItem
{
public:

	WorkItem() = delete;

	// no copy, assignment, move, move assignment
	WorkItem(const WorkItem &) = delete;
	WorkItem &operator=(const WorkItem &) = delete;
	WorkItem(WorkItem &&) = delete;
	WorkItem &operator=(WorkItem &&) = delete;

	// WorkItems sorted by name
	bool operator<=(const WorkItem &rhs) const { return (strcmp(ItemName(), rhs.ItemName()) <= 0); }

	inline void ScheduleNow()
	{
		if (_wq != nullptr) {
			_wq->Add(this);
		}
	}

	/**
	 * Switch to a different WorkQueue (the caller is responsible for synchronization).
	 */
	bool ChangeWorkQueue(const wq_config_t &config) { return Init(config); }

	const char *ItemName() const { return _item_name; }

	virtual ~WorkItem();

protected:

	explicit WorkItem(const char *name, const wq_config_t &config);

	explicit WorkItem(const char *name, const WorkItem &work_item);

	/** remove the item from the runnable queue, if it is there */
	void ScheduleClear();

protected:

	void RunPreamble()
	{
		if (_run_count == 0) {
			_time_first_run = hrt_absolute_time();
			_run_count = 1;

		} else {
			_run_count++;
		}
	}

	friend void WorkQueue::Run();
	virtual void Run() = 0;

	bool Init(const wq_config_t &config);
	void Deinit();

	float elapsed_time() const;
	float average_rate() const;
	float average_interval() const;

	hrt_abstime	_time_first_run{0};
	const char 	*_item_name;
	uint32_t	_run_count{0};

	// true while the work queue's thread is inside Run() for this item
	px4::atomic_bool	_run_in_progress{false};

private:

	WorkQueue	*_wq{nullptr};

};

} // namespace px4
