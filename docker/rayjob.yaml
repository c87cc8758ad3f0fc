# KubeRay RayJob: the paper-scale run on a Kubernetes cluster.
# 1. kubectl create secret generic ray-auth-token --from-literal=token="$(ray get-auth-token --generate)"
# 2. kubectl create secret generic datagen-s3 --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=...
# 3. kubectl apply -f docker/rayjob.yaml
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: gpnet-datagen-paper
spec:
  entrypoint: datagen run --preset paper --output s3://my-bucket/gpnet-datagen/paper.zarr --address auto --quiet
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  submissionMode: K8sJobMode
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      # The job submitter reaches the dashboard through the head's ClusterIP service, so it
      # listens in-cluster; every request needs the token. Expose no NodePort/LoadBalancer.
      serviceType: ClusterIP
      rayStartParams:
        num-cpus: "0"              # the head schedules no tasks
      template:
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000
          containers:
            - name: ray-head
              image: gpnet-datagen:0.2.0
              env: &env
                - name: RAY_AUTH_MODE
                  value: token
                - name: RAY_AUTH_TOKEN
                  valueFrom:
                    secretKeyRef: {name: ray-auth-token, key: token}
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
              envFrom: &envFrom
                - secretRef: {name: datagen-s3}
              resources:
                requests: {cpu: "2", memory: 4Gi}
                limits: {cpu: "2", memory: 4Gi}
    workerGroupSpecs:
      - groupName: cpu
        replicas: 8
        minReplicas: 1
        maxReplicas: 32
        rayStartParams: {}
        template:
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
            containers:
              - name: ray-worker
                image: gpnet-datagen:0.2.0
                env: *env
                envFrom: *envFrom
                resources:
                  requests: {cpu: "16", memory: 24Gi}
                  limits: {cpu: "16", memory: 24Gi}
