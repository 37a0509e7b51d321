/* COMPILE-ONLY STAND-IN (see ../README.md): the non-template ModuleBase of PX4 main (Feb 2026). */
#pragma once
#include <px4_platform_common/atomic.h>
#include <px4_platform_common/defines.h>

static constexpr int task_id_is_work_queue = -2;

class ModuleBase
{
public:
	struct Descriptor {
		int (*task_spawn)(int argc, char *argv[]);
		int (*custom_command)(int argc, char *argv[]);
		int (*print_usage)(const char *reason);
		px4::atomic<ModuleBase *> object{nullptr};
		int task_id{-1};
	};
	virtual ~ModuleBase() = default;
	static int main(Descriptor &desc, int argc, char *argv[]);
	virtual int print_status();
	bool should_exit() const;
	void request_stop();
	void exit_and_cleanup(Descriptor &desc);
};

void PRINT_MODULE_DESCRIPTION(const char *description);
void PRINT_MODULE_USAGE_NAME(const char *name, const char *category);
void PRINT_MODULE_USAGE_COMMAND(const char *name);
void PRINT_MODULE_USAGE_DEFAULT_COMMANDS();
#ifndef MODULE_NAME
#define MODULE_NAME "payload_mpc"
#endif
