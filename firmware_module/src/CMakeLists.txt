# PX4 out-of-tree module location: make px4_sitl EXTERNAL_MODULES_LOCATION=<path to firmware_module>
set(config_module_list_external
    modules/payload_mpc
    PARENT_SCOPE
)
