#!/usr/bin/env bash
# Makes sure nginx is installed: the cross-replica test (tests/it/replicas.rs) runs two
# replicas behind a real nginx with the router's routing (deploy/k8s/router), and
# deploy/check_k8s.py runs `nginx -t` on the router's config. From Debian's packages when
# missing (as root); the package's service is never started here: the test runs the
# binary with its own prefix, config and logs in a temp dir.
exec "$(dirname "$0")/setup_debian_tool.sh" nginx nginx ">= 1.13.10, for grpc_pass"
