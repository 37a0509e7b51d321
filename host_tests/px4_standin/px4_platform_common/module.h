/*
 * px4_platform_common/module.h: the non-template ModuleBase of PX4 main (early 2026), declared as
 * platforms/common/include/px4_platform_common/module_base.h@6e035898dd3572f13b7e47c97c01be3b8e162857
 * declares it (module.h carries the same class) and implemented after
 * platforms/common/module_base.cpp@823a8c164b81807a1ecb3422f278903cde81f602 in runtime/module.cpp:
 * a module defines `static Descriptor desc;` and `ModuleBase::Descriptor X::desc{task_spawn,
 * custom_command, print_usage};`, its <name>_main returns ModuleBase::main(desc, argc, argv);
 * start / stop / status are the default commands.
 * Difference: the stand-in's lock and unlock of px4_modules_mutex are aware of the lock-step
 * scheduler (a task waiting for it yields instead of blocking the simulation).
 * Written for this project, not PX4 code.
 */
#pragma once

#include <px4_platform_common/log.h>
#include <px4_platform_common/time.h>
#include <px4_platform_common/tasks.h>

#include <pthread.h>
#include <unistd.h>
#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus

#include <px4_platform_common/atomic.h>

/** protects module start and stop (one mutex for all modules, as in PX4) */
extern pthread_mutex_t px4_modules_mutex;

class ModuleBase
{
public:
	/** per-module function pointers and storage (object pointer, task id) */
	struct Descriptor {
		Descriptor(int (*ts)(int, char **), int (*cc)(int, char **), int (*pu)(const char *))
			: task_spawn(ts), custom_command(cc), print_usage(pu) {}

		int (*task_spawn)(int argc, char *argv[]);
		int (*custom_command)(int argc, char *argv[]);
		int (*print_usage)(const char *reason);
		px4::atomic<ModuleBase *> object{nullptr};
		int task_id{-1};
	};

	ModuleBase() = default;
	virtual ~ModuleBase() = default;

	/** entry point, called from the module's <name>_main */
	static int main(Descriptor &desc, int argc, char *argv[]);

	/** 'start': fails if running, else desc.task_spawn() */
	static int start_command(Descriptor &desc, int argc, char *argv[]);

	/** 'stop': request_stop(), then wait (10 ms steps, at most 5 s) until the module has exited */
	static int stop_command(Descriptor &desc);

	/** 'status': print_status() of the running instance */
	static int status_command(Descriptor &desc);

	/** delete the object and mark the module stopped; called from the module's own thread */
	static void exit_and_cleanup(Descriptor &desc);

	static bool is_running(const Descriptor &desc) { return desc.task_id != -1; }

	/** wait until desc.object is set (from task_spawn of a thread-based module) */
	static int wait_until_running(Descriptor &desc, int timeout_ms = 1000);

	using instantiate_fn = ModuleBase * (*)(int argc, char *argv[]);
	static int run_trampoline_impl(Descriptor &desc, instantiate_fn instantiate,
				       int argc, char *argv[]);

	/** main loop of a thread-based module */
	virtual void run() {}

	virtual int print_status();

	virtual void request_stop() { _task_should_exit.store(true); }

	bool should_exit() const { return _task_should_exit.load(); }

	template<typename T>
	static T *get_instance(Descriptor &desc)
	{
		return static_cast<T *>(desc.object.load());
	}

	static constexpr int task_id_is_work_queue = -2;

protected:
	px4::atomic_bool _task_should_exit{false};
};

#endif /* __cplusplus */

__BEGIN_DECLS

__EXPORT void PRINT_MODULE_DESCRIPTION(const char *description);
__EXPORT void PRINT_MODULE_USAGE_NAME(const char *executable_name, const char *category);
__EXPORT void PRINT_MODULE_USAGE_SUBCATEGORY(const char *subcategory);
__EXPORT void PRINT_MODULE_USAGE_NAME_SIMPLE(const char *executable_name, const char *category);
__EXPORT void PRINT_MODULE_USAGE_COMMAND_DESCR(const char *name, const char *description);

#define PRINT_MODULE_USAGE_COMMAND(name) \
	PRINT_MODULE_USAGE_COMMAND_DESCR(name, NULL);

#define PRINT_MODULE_USAGE_DEFAULT_COMMANDS() \
	PRINT_MODULE_USAGE_COMMAND("stop"); \
	PRINT_MODULE_USAGE_COMMAND_DESCR("status", "print status info");

__EXPORT void PRINT_MODULE_USAGE_PARAMS_I2C_SPI_DRIVER(bool i2c_support, bool spi_support);
__EXPORT void PRINT_MODULE_USAGE_PARAMS_I2C_ADDRESS(uint8_t default_address);
__EXPORT void PRINT_MODULE_USAGE_PARAMS_I2C_KEEP_RUNNING_FLAG(void);
__EXPORT void PRINT_MODULE_USAGE_PARAM_INT(char option_char, int default_val, int min_val, int max_val,
		const char *description, bool is_optional);
__EXPORT void PRINT_MODULE_USAGE_PARAM_FLOAT(char option_char, float default_val, float min_val, float max_val,
		const char *description, bool is_optional);
__EXPORT void PRINT_MODULE_USAGE_PARAM_FLAG(char option_char, const char *description, bool is_optional);
__EXPORT void PRINT_MODULE_USAGE_PARAM_STRING(char option_char, const char *default_val, const char *values,
		const char *description, bool is_optional);
__EXPORT void PRINT_MODULE_USAGE_PARAM_COMMENT(const char *comment);
__EXPORT void PRINT_MODULE_USAGE_ARG(const char *values, const char *description, bool is_optional);

__END_DECLS
