# The generated code (float) and the adapter are compiled into the module.
set(SP_ROOT ${CMAKE_CURRENT_LIST_DIR}/../../..)
set(SP_GEN ${SP_ROOT}/../generated/float CACHE PATH "generated code of the payload configuration")
px4_add_module(
	MODULE modules__payload_mpc
	MAIN payload_mpc
	STACK_MAIN 2048
	STACK_MAX 1536
	COMPILE_FLAGS
		-I${SP_GEN}
		-I${SP_ROOT}/adapter
	INCLUDES
		${SP_GEN}
		${SP_ROOT}/adapter
	SRCS
		PayloadMpc.cpp
		PayloadMpc.hpp
		${SP_ROOT}/adapter/sp_adapter.c
		${SP_GEN}/sp_kf.c
		${SP_GEN}/sp_mpc.c
		${SP_GEN}/sp_plan.c
	MODULE_CONFIG
		module.yaml
	EXTERNAL
)
