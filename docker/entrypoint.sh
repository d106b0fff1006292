#!/bin/sh
# The images' entrypoint: a container started as root with a credentials folder owned by someone
# else (compose.yaml's, which skidsim-compose-init gave to the owner of the checkout or to
# SKIDSIM_USER) runs its command as that owner, so that what the run writes belongs to the user
# who started it. Otherwise the command runs as it is.
set -e
if [ "$(id -u)" = 0 ] && [ -d /credentials ]; then
    owner=$(stat -c %u:%g /credentials)
    if [ "$owner" != 0:0 ]; then
        exec setpriv --reuid="${owner%:*}" --regid="${owner#*:}" --clear-groups -- "$@"
    fi
fi
exec "$@"
