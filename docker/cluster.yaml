# Ray cluster launcher (AWS): `ray up docker/cluster.yaml`, then from your machine
#   ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       datagen run --preset paper --output s3://my-bucket/gpnet-datagen/paper.zarr --address auto
# through `ray dashboard docker/cluster.yaml` (an SSH tunnel: the dashboard is never exposed).
cluster_name: gpnet-datagen
max_workers: 16
upscaling_speed: 1.0
docker:
  image: gpnet-datagen:0.2.0
  container_name: ray
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --env RAY_AUTH_MODE=token
    - --env RAY_AUTH_TOKEN_PATH=/home/ray/.ray/auth_token
provider:
  type: aws
  region: us-east-1
  cache_stopped_nodes: false
auth:
  ssh_user: ubuntu
available_node_types:
  head:
    resources: {CPU: 0}
    node_config:
      InstanceType: m6i.large
  cpu_worker:
    min_workers: 1
    max_workers: 16
    resources: {}
    node_config:
      InstanceType: c6i.4xlarge
head_node_type: head
file_mounts:
  # the same token on every node; make it with `ray get-auth-token --generate`
  /home/ray/.ray/auth_token: ~/.ray/auth_token
head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats
