# A smooth-mpc campaign as a Kubernetes Indexed Job (one shard per completion index), then a
# merge Job. An image with `smpc` on its PATH (e.g. built from this repository with
# `cargo build --release`) and a ReadWriteMany volume for the shards are assumed:
#
#   kubectl apply -f python/cluster/k8s-campaign.yaml            # both Jobs
#   kubectl wait --for=condition=complete job/smpc-campaign-merge --timeout=24h
#
# The merge Job waits until all 16 shard directories exist (a shard's files appear together,
# by one rename, when it has finished), then merges them: the same files as one unsharded
# campaign. A shard that fails past its retries leaves the merge waiting: delete the Jobs
# (`kubectl delete -f`). JOB_COMPLETION_INDEX is 0-based; smpc's shards are 1-based.
apiVersion: batch/v1
kind: Job
metadata:
  name: smpc-campaign
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.com/smooth-mpc:0.1.0
          command: ["sh", "-c"]
          args:
            - >-
              smpc campaign --model cart_pole --task upright --controllers smooth
              --runs 10000 --disturbance uniform
              --shard $((JOB_COMPLETION_INDEX + 1))/16 --jobs 2
              --out /results/shards/$((JOB_COMPLETION_INDEX + 1))
          resources:
            requests: {cpu: "2", memory: 1Gi}
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: smpc-results}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: smpc-campaign-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: merge
          image: registry.example.com/smooth-mpc:0.1.0
          command: ["sh", "-c"]
          args:
            - >-
              until [ "$(ls /results/shards/*/campaign.json 2>/dev/null | wc -l)" -eq 16 ]; do sleep 10; done;
              smpc campaign-merge /results/shards/* --out /results/campaign
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: smpc-results}
