/* TEST-ONLY topics for host_tests/test_px4_standin_runtime.py (not PX4 messages). */
#pragma once

#include <stdint.h>
#include <uORB/uORB.h>

struct test_value_s {
	uint64_t timestamp;
	int32_t value;
	uint8_t _padding0[4];
};

struct test_queued_s {
	uint64_t timestamp;
	int32_t value;
	uint8_t _padding0[4];
#ifdef __cplusplus
	static constexpr uint8_t ORB_QUEUE_LENGTH = 4;
#endif
};

ORB_DECLARE(test_value);
ORB_DECLARE(test_queued);
ORB_DECLARE(test_other);
