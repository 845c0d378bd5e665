# A platoon campaign as a Kubernetes Indexed Job: pod i runs shard i+1 of N
# (JOB_COMPLETION_INDEX -> --shard), each into /results/shard-<k>-of-<N> on a shared volume;
# the second Job merges them once the first has completed. docs/deploy.md has the steps:
#
#   kubectl create configmap platoon-campaign --from-file=campaign.toml=CAMPAIGN \
#       --from-file=base.toml=BASE_SCENARIO        # the campaign's base = "base.toml"
#   kubectl apply -f deploy/k8s/campaign-job.yaml -l stage=shards   # volume and shards
#   kubectl wait --for=condition=complete --timeout=24h job/platoon-campaign
#   kubectl apply -f deploy/k8s/campaign-job.yaml -l stage=merge    # then the merge
#
# The image holds the platoon binary on PATH (build it from the repository with
# `cargo build --release` and copy target/release/platoon into any glibc-based image).
# N is `completions` here and SHARDS below: keep them equal.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: platoon-results
  labels: {app: platoon, stage: shards}
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: platoon-campaign
  labels: {app: platoon, stage: shards}
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: shard
          image: platoon-emu:latest
          env:
            - name: SHARDS
              value: "8"
          command: ["/bin/sh", "-c"]
          # A restarted pod resumes its shard: --resume keeps the rows already written.
          args:
            - >-
              k=$((JOB_COMPLETION_INDEX + 1));
              exec platoon campaign /campaign/campaign.toml --shard "$k/$SHARDS" --resume
              --out "/results/shard-$k-of-$SHARDS"
          resources:
            requests: {cpu: "2", memory: 1Gi}
          volumeMounts:
            - {name: campaign, mountPath: /campaign, readOnly: true}
            - {name: results, mountPath: /results}
      volumes:
        - name: campaign
          configMap: {name: platoon-campaign}
        - name: results
          persistentVolumeClaim: {claimName: platoon-results}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: platoon-campaign-merge
  labels: {app: platoon, stage: merge}
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: platoon-emu:latest
          command: ["/bin/sh", "-c"]
          args:
            - exec platoon campaign merge /results/shard-*-of-* --out /results/merged
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: platoon-results}
