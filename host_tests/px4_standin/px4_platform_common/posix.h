/*
 * px4_platform_common/posix.h: only what the stand-in provides of it (the task and time API; PX4's
 * file, poll and semaphore wrappers are not stood in). Written for this project, not PX4 code.
 */
#pragma once

#include <px4_platform_common/defines.h>
#include <px4_platform_common/tasks.h>
#include <px4_platform_common/time.h>
