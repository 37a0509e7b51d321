/*
 * px4_platform_common/px4_work_queue/WorkQueue.hpp: the public part of PX4 main's WorkQueue
 * (platforms/common/include/px4_platform_common/px4_work_queue/WorkQueue.hpp@023e6134671317f7624f41dcdbff4941bc179ce6);
 * the private state (queue, attached items, worker thread) lives in the runtime
 * (runtime/work_queue.cpp) behind an opaque pointer. Run() is the worker's loop: it pops the queued
 * items in order (an item already queued is not queued twice) and runs each, the queue's lock
 * released, as PX4's WorkQueue::Run does. Written for this project, not PX4 code.
 */
#pragma once

#include "WorkQueueManager.hpp"

#include <px4_platform_common/atomic.h>
#include <px4_platform_common/defines.h>

namespace px4
{

class WorkItem;

class WorkQueue
{
public:
	explicit WorkQueue(const wq_config_t &wq_config);
	WorkQueue() = delete;

	// no copy, assignment, move, move assignment
	WorkQueue(const WorkQueue &) = delete;
	WorkQueue &operator=(const WorkQueue &) = delete;
	WorkQueue(WorkQueue &&) = delete;
	WorkQueue &operator=(WorkQueue &&) = delete;

	~WorkQueue();

	const wq_config_t &get_config() const { return _config; }
	const char *get_name() const { return _config.name; }

	bool Attach(WorkItem *item);
	void Detach(WorkItem *item);

	void Add(WorkItem *item);
	void Remove(WorkItem *item);

	void Clear();

	void Run();

	void request_stop();

	void print_status(bool last = false);

	struct Impl; /* the stand-in's state (runtime/work_queue.cpp) */

private:
	friend WorkQueue *WorkQueueFindOrCreate(const wq_config_t &new_wq);

	const wq_config_t _config;
	Impl *_impl;
};

} // namespace px4
