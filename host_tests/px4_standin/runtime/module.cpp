/*
 * ModuleBase (px4_platform_common/module.h), the PRINT_MODULE_* helpers and the stand-in's shell.
 * ModuleBase follows PX4 main's platforms/common/module_base.cpp@823a8c164b81807a1ecb3422f278903cde81f602
 * (main: help/start/status/stop, else custom_command under the lock; stop: request_stop, then wait
 * in 10 ms steps, at most 5 s, then force: delete the task and the object), PRINT_MODULE_* after
 * platforms/common/module.cpp@f66bdc0f22d072fcb9b4a57c12e9beae302e16fc. Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "module"
#endif

#include "internal.hpp"

#include <px4_platform_common/module.h>
#include <px4_platform_common/log.h>
#include <sim/px4_standin_sim.h>

#include <cstring>
#include <mutex>
#include <string>
#include <vector>

pthread_mutex_t px4_modules_mutex = PTHREAD_MUTEX_INITIALIZER;

namespace
{

void lock_module()
{
	px4_standin::sim_mutex_lock(&px4_modules_mutex);
}

void unlock_module()
{
	px4_standin::sim_mutex_unlock(&px4_modules_mutex);
}

struct Registry {
	std::mutex mtx;
	std::vector<ModuleBase::Descriptor *> descriptors; // every Descriptor ModuleBase::main has seen
	std::vector<std::pair<std::string, int (*)(int, char **)>> mains;
};

Registry &registry()
{
	static Registry *r = new Registry();
	return *r;
}

void remember(ModuleBase::Descriptor &desc)
{
	Registry &r = registry();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (ModuleBase::Descriptor *d : r.descriptors) {
		if (d == &desc) {
			return;
		}
	}

	r.descriptors.push_back(&desc);
}

int (*find_main(const std::string &name))(int, char **)
{
	Registry &r = registry();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (auto &m : r.mains) {
		if (m.first == name) {
			return m.second;
		}
	}

	return nullptr;
}

std::vector<std::string> split(const char *cmdline)
{
	std::vector<std::string> words;
	std::string w;

	for (const char *c = cmdline; c != nullptr && *c != '\0'; ++c) {
		if (*c == ' ' || *c == '\t' || *c == '\n') {
			if (!w.empty()) {
				words.push_back(w);
				w.clear();
			}

		} else {
			w += *c;
		}
	}

	if (!w.empty()) {
		words.push_back(w);
	}

	return words;
}

} // namespace

/* ---- ModuleBase ------------------------------------------------------------------------------ */

int ModuleBase::print_status()
{
	PX4_INFO_RAW("running\n");
	return 0;
}

/* The module's own functions are reached only through the pointers of the Descriptor it hands to
 * main() (PX4's API: the module defines `ModuleBase::Descriptor X::desc{task_spawn, custom_command,
 * print_usage}`), and its object through ModuleBase's virtuals: the runtime names nothing of a
 * module, so a module depends on the runtime and never the other way round. */
int ModuleBase::main(Descriptor &desc, int argc, char *argv[])
{
	remember(desc);

	if (argc <= 1 ||
	    strcmp(argv[1], "-h")    == 0 ||
	    strcmp(argv[1], "help")  == 0 ||
	    strcmp(argv[1], "info")  == 0 ||
	    strcmp(argv[1], "usage") == 0) {
		return (*desc.print_usage)(nullptr);
	}

	if (strcmp(argv[1], "start") == 0) {
		// pass 'start' too: px4_getopt ignores the first argument
		return start_command(desc, argc - 1, argv + 1);
	}

	if (strcmp(argv[1], "status") == 0) {
		return status_command(desc);
	}

	if (strcmp(argv[1], "stop") == 0) {
		return stop_command(desc);
	}

	lock_module();
	const int ret = (*desc.custom_command)(argc - 1, argv + 1);
	unlock_module();
	return ret;
}

int ModuleBase::start_command(Descriptor &desc, int argc, char *argv[])
{
	int ret = 0;
	lock_module();

	if (is_running(desc)) {
		ret = -1;
		PX4_ERR("Task already running");

	} else {
		ret = (*desc.task_spawn)(argc, argv);

		if (ret < 0) {
			PX4_ERR("Task start failed (%i)", ret);
		}
	}

	unlock_module();
	return ret;
}

int ModuleBase::stop_command(Descriptor &desc)
{
	int ret = 0;
	lock_module();

	if (is_running(desc)) {
		ModuleBase *object = desc.object.load();

		if (object) {
			object->request_stop();

			unsigned int i = 0;

			do {
				unlock_module();
				px4_usleep(10000); // 10 ms
				lock_module();

				if (++i > 500 && desc.task_id != -1) { // wait at most 5 s
					PX4_ERR("timeout, forcing stop");

					if (desc.task_id != task_id_is_work_queue) {
						px4_task_delete(desc.task_id);
					}

					desc.task_id = -1;

					delete desc.object.load();
					desc.object.store(nullptr);

					ret = -1;
					break;
				}
			} while (desc.task_id != -1);

		} else {
			// a work queue module whose object was never set: mark it stopped
			desc.task_id = -1;
		}
	}

	unlock_module();
	return ret;
}

int ModuleBase::status_command(Descriptor &desc)
{
	int ret = -1;
	lock_module();

	if (is_running(desc) && desc.object.load()) {
		ret = desc.object.load()->print_status();

	} else {
		PX4_INFO("not running");
	}

	unlock_module();
	return ret;
}

void ModuleBase::exit_and_cleanup(Descriptor &desc)
{
	// under the lock: a parent still in task_spawn must not see a half-started module; the object is
	// deleted inside the lock
	lock_module();

	delete desc.object.load();
	desc.object.store(nullptr);

	desc.task_id = -1; // lets a waiting stop_command continue
	unlock_module();
}

int ModuleBase::wait_until_running(Descriptor &desc, int timeout_ms)
{
	int i = 0;

	do {
		px4_usleep(2000);

	} while (!desc.object.load() && ++i < timeout_ms / 2);

	if (i >= timeout_ms / 2) {
		PX4_ERR("Timed out while waiting for thread to start");
		return -1;
	}

	return 0;
}

int ModuleBase::run_trampoline_impl(Descriptor &desc, instantiate_fn instantiate, int argc, char *argv[])
{
	int ret = 0;

	// the task name is not needed here
	argc -= 1;
	argv += 1;

	ModuleBase *object = instantiate(argc, argv);
	desc.object.store(object);

	if (object) {
		object->run();

	} else {
		PX4_ERR("failed to instantiate object");
		ret = -1;
	}

	exit_and_cleanup(desc);

	return ret;
}

/* ---- PRINT_MODULE_* ------------------------------------------------------------------------- */

void PRINT_MODULE_DESCRIPTION(const char *description)
{
	PX4_INFO_RAW("%s\n\n", description);
}

void PRINT_MODULE_USAGE_NAME(const char *executable_name, const char *category)
{
	(void)category;
	PX4_INFO_RAW("Usage: %s <command> [arguments...]\n", executable_name);
	PX4_INFO_RAW(" Commands:\n");
}

void PRINT_MODULE_USAGE_SUBCATEGORY(const char *subcategory)
{
	(void)subcategory;
}

void PRINT_MODULE_USAGE_NAME_SIMPLE(const char *executable_name, const char *category)
{
	(void)category;
	PX4_INFO_RAW("Usage: %s [arguments...]\n", executable_name);
}

void PRINT_MODULE_USAGE_COMMAND_DESCR(const char *name, const char *description)
{
	if (description) {
		PX4_INFO_RAW("\n   %-13s %s\n", name, description);

	} else {
		PX4_INFO_RAW("\n   %s\n", name);
	}
}

void PRINT_MODULE_USAGE_PARAM_COMMENT(const char *comment)
{
	PX4_INFO_RAW("\n %s\n", comment);
}

void PRINT_MODULE_USAGE_PARAMS_I2C_SPI_DRIVER(bool i2c_support, bool spi_support)
{
	if (i2c_support) {
		PRINT_MODULE_USAGE_PARAM_FLAG('I', "Internal I2C bus(es)", true);
		PRINT_MODULE_USAGE_PARAM_FLAG('X', "External I2C bus(es)", true);
	}

	if (spi_support) {
		PRINT_MODULE_USAGE_PARAM_FLAG('s', "Internal SPI bus(es)", true);
		PRINT_MODULE_USAGE_PARAM_FLAG('S', "External SPI bus", true);
	}

	PRINT_MODULE_USAGE_PARAM_INT('b', -1, 0, 16, "board-specific bus (default=all) (external SPI: n-th bus (default=1))", true);

	if (spi_support) {
		PRINT_MODULE_USAGE_PARAM_INT('c', -1, 0, 31, "chip-select pin (for internal SPI) or index (for external SPI)", true);
		PRINT_MODULE_USAGE_PARAM_INT('m', -1, 0, 3, "SPI mode", true);
	}

	PRINT_MODULE_USAGE_PARAM_INT('f', -1, 0, 100000, "bus frequency in kHz", true);
	PRINT_MODULE_USAGE_PARAM_FLAG('q', "quiet startup (no message if no device found)", true);
}

void PRINT_MODULE_USAGE_PARAMS_I2C_ADDRESS(uint8_t default_address)
{
	PRINT_MODULE_USAGE_PARAM_INT('a', default_address, 0, 0xff, "I2C address", true);
}

void PRINT_MODULE_USAGE_PARAMS_I2C_KEEP_RUNNING_FLAG(void)
{
	PRINT_MODULE_USAGE_PARAM_FLAG('k', "if initialization (probing) fails, keep retrying periodically", true);
}

void PRINT_MODULE_USAGE_PARAM_INT(char option_char, int default_val, int min_val, int max_val,
				  const char *description, bool is_optional)
{
	(void)min_val;
	(void)max_val;

	if (is_optional) {
		PX4_INFO_RAW("     [-%c <val>]  %s\n", option_char, description);

		if (default_val != -1) {
			PX4_INFO_RAW("                 default: %i\n", default_val);
		}

	} else {
		PX4_INFO_RAW("     -%c <val>    %s\n", option_char, description);
	}
}

void PRINT_MODULE_USAGE_PARAM_FLOAT(char option_char, float default_val, float min_val, float max_val,
				    const char *description, bool is_optional)
{
	(void)min_val;
	(void)max_val;

	if (is_optional) {
		PX4_INFO_RAW("     [-%c <val>]  %s\n", option_char, description);

		if (PX4_ISFINITE(default_val)) {
			PX4_INFO_RAW("                 default: %.1f\n", static_cast<double>(default_val));
		}

	} else {
		PX4_INFO_RAW("     -%c <val>    %s\n", option_char, description);
	}
}

void PRINT_MODULE_USAGE_PARAM_FLAG(char option_char, const char *description, bool is_optional)
{
	if (is_optional) {
		PX4_INFO_RAW("     [-%c]        %s\n", option_char, description);

	} else {
		PX4_INFO_RAW("     -%c          %s\n", option_char, description);
	}
}

void PRINT_MODULE_USAGE_PARAM_STRING(char option_char, const char *default_val, const char *values,
				     const char *description, bool is_optional)
{
	if (is_optional) {
		PX4_INFO_RAW("     [-%c <val>]  %s\n", option_char, description);

	} else {
		PX4_INFO_RAW("     -%c <val>    %s\n", option_char, description);
	}

	if (values) {
		if (default_val) {
			PX4_INFO_RAW("                 values: %s, default: %s\n", values, default_val);

		} else {
			PX4_INFO_RAW("                 values: %s\n", values);
		}

	} else if (default_val) {
		PX4_INFO_RAW("                 default: %s\n", default_val);
	}
}

void PRINT_MODULE_USAGE_ARG(const char *values, const char *description, bool is_optional)
{
	if (is_optional) {
		PX4_INFO_RAW("     [%-9s] %s\n", values, description);

	} else {
		PX4_INFO_RAW("     %-11s %s\n", values, description);
	}
}

/* ---- the simulation's C API (shell) ---------------------------------------------------------- */

int px4_standin_register_main(const char *name, int (*main_fn)(int argc, char **argv))
{
	if (name == nullptr || main_fn == nullptr) {
		return -1;
	}

	Registry &r = registry();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (auto &m : r.mains) {
		if (m.first == name) {
			m.second = main_fn;
			return 0;
		}
	}

	r.mains.emplace_back(name, main_fn);
	return 0;
}

int px4_standin_command(const char *cmdline)
{
	std::vector<std::string> words = split(cmdline);

	if (words.empty()) {
		return -1;
	}

	int (*main_fn)(int, char **) = find_main(words[0]);

	if (main_fn == nullptr) {
		PX4_ERR("command not found: %s", words[0].c_str());
		return -1;
	}

	std::vector<char *> argv;

	for (std::string &w : words) {
		argv.push_back(&w[0]);
	}

	argv.push_back(nullptr);
	return main_fn(static_cast<int>(words.size()), argv.data());
}

int px4_standin_command_start(const char *cmdline)
{
	if (px4_standin::self() != nullptr) {
		return -1;
	}

	std::vector<std::string> words = split(cmdline);

	if (words.empty()) {
		return -1;
	}

	int (*main_fn)(int, char **) = find_main(words[0]);

	if (main_fn == nullptr) {
		PX4_ERR("command not found: %s", words[0].c_str());
		return -1;
	}

	std::vector<const char *> argv;

	for (const std::string &w : words) {
		argv.push_back(w.c_str());
	}

	px4_standin::SimThread *t = px4_standin::start_task(words[0].c_str(), px4_standin::ThreadKind::Shell,
				    SCHED_PRIORITY_DEFAULT, main_fn, argv.data(), static_cast<int>(argv.size()));

	if (t == nullptr) {
		return -1;
	}

	const int handle = t->id;
	px4_standin_advance_to(px4_standin_now()); // as far as it gets at the current time
	return handle;
}

int px4_standin_command_status(int handle, int *ret)
{
	px4_standin::Runtime &r = px4_standin::rt();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (px4_standin::SimThread *t : r.threads) {
		if (t->id == handle && t->kind == px4_standin::ThreadKind::Shell) {
			if (t->state == px4_standin::ThreadState::Finished || t->state == px4_standin::ThreadState::Parked) {
				if (ret != nullptr) {
					*ret = (t->state == px4_standin::ThreadState::Finished) ? t->exit_code : -1;
				}

				return 1;
			}

			return 0;
		}
	}

	return -1;
}

namespace px4_standin
{

void module_reset()
{
	std::vector<ModuleBase::Descriptor *> descriptors;
	{
		Registry &r = registry();
		std::lock_guard<std::mutex> lg(r.mtx);
		descriptors = r.descriptors;
	}

	if (pthread_mutex_trylock(&px4_modules_mutex) != 0) {
		// held by a task that is about to be parked (it never lets go): start over with a free lock
		pthread_mutex_t fresh = PTHREAD_MUTEX_INITIALIZER;
		memcpy(&px4_modules_mutex, &fresh, sizeof(fresh));

	} else {
		pthread_mutex_unlock(&px4_modules_mutex);
	}

	for (ModuleBase::Descriptor *d : descriptors) {
		if (d->task_id != -1) {
			delete d->object.load();
			d->object.store(nullptr);
			d->task_id = -1;
		}
	}
}

} // namespace px4_standin
