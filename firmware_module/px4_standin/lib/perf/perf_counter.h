/* COMPILE-ONLY STAND-IN (see ../../README.md). */
#pragma once
enum PerfCounterType { PC_COUNT, PC_ELAPSED, PC_INTERVAL };
typedef struct perf_ctr_header *perf_counter_t;
perf_counter_t perf_alloc(enum PerfCounterType type, const char *name);
void perf_free(perf_counter_t handle);
void perf_begin(perf_counter_t handle);
void perf_end(perf_counter_t handle);
void perf_count(perf_counter_t handle);
void perf_print_counter(perf_counter_t handle);
