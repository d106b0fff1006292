#!/bin/sh
# The plant's, the controller's or the trajectory's container under compose (compose.yaml):
#
#     skidsim-role ROLE [SERVICE FLAGS...]
#
# runs the role's service (`ROLE-service --name=ROLE FLAGS...`), or, when SKIDSIM_<ROLE>_COMPONENT
# names a Python class (FILE.py:CLASS, FILE relative to the components folder mounted at
# /components), that class in the service's place (`python -m skidsim.component`,
# docs/components.md), with the settings the services read from the environment.
set -e
role=$1
shift
case $role in
    plant) spec=${SKIDSIM_PLANT_COMPONENT:-} ;;
    controller) spec=${SKIDSIM_CONTROLLER_COMPONENT:-} ;;
    trajectory) spec=${SKIDSIM_TRAJECTORY_COMPONENT:-} ;;
    *) echo "skidsim-role: no role '$role' (plant, controller, trajectory)" >&2; exit 2 ;;
esac
if [ -z "$spec" ]; then
    exec "$role-service" --name="$role" "$@"
fi
echo "skidsim-role: the $role is the Python component $spec" >&2
set -- python3 -m skidsim.component "/components/$spec" --role "$role" \
    --run-id "$SKIDSIM_RUN_ID" --connect "$SKIDSIM_CONNECT" --listen "$SKIDSIM_LISTEN" \
    --join-timeout "${SKIDSIM_JOIN_TIMEOUT:-30}"
if [ -n "${SKIDSIM_CREDENTIALS:-}" ]; then
    set -- "$@" --credentials "$SKIDSIM_CREDENTIALS"
fi
if [ "${SKIDSIM_LOWLATENCY:-false}" = true ]; then
    set -- "$@" --lowlatency
fi
exec "$@"
