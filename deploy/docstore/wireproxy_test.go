package main

import (
	"bufio"
	"encoding/binary"
	"io"
	"log/slog"
	"net"
	"sync"
	"sync/atomic"
	"testing"
	"time"
)

// bsonDoc encodes {key: "x"} (one string element) as BSON.
func bsonDoc(key string) []byte { return bsonDocOn(key, "x") }

// bsonDocOn encodes {key: value} (one string element) as BSON.
func bsonDocOn(key, value string) []byte {
	val := []byte(value + "\x00")
	elem := append([]byte{0x02}, append([]byte(key), 0)...)
	elem = binary.LittleEndian.AppendUint32(elem, uint32(len(val)))
	elem = append(elem, val...)
	doc := binary.LittleEndian.AppendUint32(nil, uint32(4+len(elem)+1))
	doc = append(doc, elem...)
	return append(doc, 0)
}

// buildOpMsg builds an OP_MSG with a document-sequence section first (as some
// drivers send) when withSequence is set, then the body section.
func buildOpMsg(requestID, responseTo int32, flags uint32, command string, withSequence bool) []byte {
	return buildOpMsgOn(requestID, responseTo, flags, command, "x", withSequence)
}

// buildOpMsgOn is buildOpMsg for a command on the given collection.
func buildOpMsgOn(requestID, responseTo int32, flags uint32, command, collection string, withSequence bool) []byte {
	body := binary.LittleEndian.AppendUint32(nil, flags)
	if withSequence {
		doc := bsonDoc("a")
		ident := []byte("documents\x00")
		body = append(body, 1)
		body = binary.LittleEndian.AppendUint32(body, uint32(4+len(ident)+len(doc)))
		body = append(body, ident...)
		body = append(body, doc...)
	}
	body = append(body, 0)
	body = append(body, bsonDocOn(command, collection)...)
	msg := binary.LittleEndian.AppendUint32(nil, uint32(headerLen+len(body)))
	msg = binary.LittleEndian.AppendUint32(msg, uint32(requestID))
	msg = binary.LittleEndian.AppendUint32(msg, uint32(responseTo))
	msg = binary.LittleEndian.AppendUint32(msg, opMsg)
	return append(msg, body...)
}

func parse(t *testing.T, raw []byte) *wireMessage {
	t.Helper()
	m, err := readWireMessage(bufio.NewReader(bytesReader(raw)))
	if err != nil {
		t.Fatalf("readWireMessage: %v", err)
	}
	return m
}

type byteReader struct {
	b []byte
}

func (r *byteReader) Read(p []byte) (int, error) {
	if len(r.b) == 0 {
		return 0, io.EOF
	}
	n := copy(p, r.b)
	r.b = r.b[n:]
	return n, nil
}

func bytesReader(b []byte) io.Reader { return &byteReader{b: b} }

func TestCommandNameAndWriteDetection(t *testing.T) {
	cases := []struct {
		command  string
		sequence bool
		write    bool
	}{
		{"insert", true, true},
		{"update", false, true},
		{"findAndModify", false, true},
		{"createIndexes", false, true},
		{"find", false, false},
		{"aggregate", false, false},
		{"hello", false, false},
		{"getMore", false, false},
	}
	for _, c := range cases {
		m := parse(t, buildOpMsg(7, 0, 0, c.command, c.sequence))
		if got, coll := m.command(); got != c.command || coll != "x" {
			t.Errorf("command = %q on %q, want %q on \"x\"", got, coll, c.command)
		}
		if got := m.lockKey() != ""; got != c.write {
			t.Errorf("%s: isWrite = %v, want %v", c.command, got, c.write)
		}
		if m.requestID != 7 {
			t.Errorf("requestID = %d, want 7", m.requestID)
		}
	}
}

func TestRejectsBrokenLength(t *testing.T) {
	raw := buildOpMsg(1, 0, 0, "find", false)
	binary.LittleEndian.PutUint32(raw[0:4], 3)
	if _, err := readWireMessage(bufio.NewReader(bytesReader(raw))); err == nil {
		t.Fatal("length 3 accepted")
	}
}

// fakeUpstream answers every request after a delay and records how many
// write and read requests it handles at the same time.
type fakeUpstream struct {
	ln                  net.Listener
	delay               time.Duration
	writes, reads       atomic.Int32
	maxWrites, maxReads atomic.Int32
	exclusive           atomic.Bool  // an exclusive-lock write is being handled
	overlaps            atomic.Int32 // writes that ran beside an exclusive-lock write
}

func newFakeUpstream(t *testing.T, delay time.Duration) *fakeUpstream {
	ln, err := net.Listen("tcp", "127.0.0.1:0")
	if err != nil {
		t.Fatal(err)
	}
	u := &fakeUpstream{ln: ln, delay: delay}
	go func() {
		for {
			c, err := ln.Accept()
			if err != nil {
				return
			}
			go u.serve(c)
		}
	}()
	t.Cleanup(func() { ln.Close() })
	return u
}

func raiseMax(max *atomic.Int32, v int32) {
	for {
		old := max.Load()
		if v <= old || max.CompareAndSwap(old, v) {
			return
		}
	}
}

func (u *fakeUpstream) serve(c net.Conn) {
	defer c.Close()
	r := bufio.NewReader(c)
	for {
		m, err := readWireMessage(r)
		if err != nil {
			return
		}
		key := m.lockKey()
		counter, max := &u.reads, &u.maxReads
		if key != "" {
			counter, max = &u.writes, &u.maxWrites
		}
		n := counter.Add(1)
		raiseMax(max, n)
		excl := key == exclusiveLock
		if key != "" && (u.exclusive.Load() || (excl && n > 1)) {
			u.overlaps.Add(1)
		}
		if excl {
			u.exclusive.Store(true)
		}
		time.Sleep(u.delay)
		if excl {
			u.exclusive.Store(false)
		}
		counter.Add(-1)
		if _, err := c.Write(buildOpMsg(m.requestID+1000, m.requestID, 0, "ok", false)); err != nil {
			return
		}
	}
}

func startProxy(t *testing.T, upstream string) (*wireProxy, string) {
	t.Helper()
	ln, err := net.Listen("tcp", "127.0.0.1:0")
	if err != nil {
		t.Fatal(err)
	}
	p := newWireProxy(func() (net.Conn, error) { return net.Dial("tcp", upstream) },
		slog.New(slog.NewTextHandler(io.Discard, nil)))
	go p.serve(ln)
	t.Cleanup(func() { ln.Close(); p.shutdown(0) })
	return p, ln.Addr().String()
}

// roundTrip sends one request (a command on collection "x") and waits for the reply to it.
func roundTrip(t *testing.T, c net.Conn, r *bufio.Reader, id int32, command string) {
	t.Helper()
	roundTripOn(t, c, r, id, command, "x")
}

// roundTripOn is roundTrip for a command on the given collection.
func roundTripOn(t *testing.T, c net.Conn, r *bufio.Reader, id int32, command, collection string) {
	t.Helper()
	if _, err := c.Write(buildOpMsgOn(id, 0, 0, command, collection, false)); err != nil {
		t.Errorf("write: %v", err)
		return
	}
	m, err := readWireMessage(r)
	if err != nil {
		t.Errorf("read reply: %v", err)
		return
	}
	if m.responseTo != id {
		t.Errorf("reply to %d, want %d", m.responseTo, id)
	}
}

// concurrentClients runs body for n clients at once, each on its own connection to addr.
func concurrentClients(t *testing.T, addr string, n int, body func(client int, c net.Conn, r *bufio.Reader)) {
	t.Helper()
	var wg sync.WaitGroup
	for client := 0; client < n; client++ {
		wg.Add(1)
		go func(client int) {
			defer wg.Done()
			c, err := net.Dial("tcp", addr)
			if err != nil {
				t.Error(err)
				return
			}
			defer c.Close()
			body(client, c, bufio.NewReader(c))
		}(client)
	}
	wg.Wait()
}

func TestWritesSerialisedReadsConcurrent(t *testing.T) {
	up := newFakeUpstream(t, 15*time.Millisecond)
	_, addr := startProxy(t, up.ln.Addr().String())

	// The writes first, then every client's reads at once. A read right after each write never
	// overlapped another but by chance: the serialised writes pace the clients one write apart, and a
	// read takes as long as a write (it failed 8 of 10 runs on an idle machine).
	const clients = 6
	var written sync.WaitGroup
	written.Add(clients)
	concurrentClients(t, addr, clients, func(client int, c net.Conn, r *bufio.Reader) {
		for i := 0; i < 4; i++ {
			roundTrip(t, c, r, int32(client*100+i), "update")
		}
		written.Done()
		all := make(chan struct{})
		go func() { written.Wait(); close(all) }()
		select {
		case <-all:
		case <-time.After(5 * time.Second):
			t.Error("the other clients did not finish their writes")
		}
		for i := 0; i < 4; i++ {
			roundTrip(t, c, r, int32(client*100+50+i), "find")
		}
	})
	if got := up.maxWrites.Load(); got != 1 {
		t.Errorf("upstream saw %d writes at once, want 1", got)
	}
	if got := up.maxReads.Load(); got < 2 {
		t.Errorf("upstream saw at most %d reads at once; reads should not be serialised", got)
	}
}

// Data writes to different collections run at the same time; data writes to
// one are serialised; schema writes run with no other write.
func TestWriteLockIsPerCollection(t *testing.T) {
	up := newFakeUpstream(t, 30*time.Millisecond)
	_, addr := startProxy(t, up.ln.Addr().String())
	collections := []string{"task_results", "plan_runs", "plan_runs", "schema"}
	concurrentClients(t, addr, len(collections), func(client int, c net.Conn, r *bufio.Reader) {
		command, coll := "update", collections[client]
		if coll == "schema" {
			command = "createIndexes"
		}
		for i := 0; i < 4; i++ {
			roundTripOn(t, c, r, int32(client*100+i), command, coll)
		}
	})
	if got := up.maxWrites.Load(); got != 2 {
		t.Errorf("upstream saw at most %d writes at once, want 2 (one per collection)", got)
	}
	if got := up.overlaps.Load(); got != 0 {
		t.Errorf("%d writes ran beside a schema write", got)
	}
}

func TestLockReleasedWhenClientVanishes(t *testing.T) {
	up := newFakeUpstream(t, 50*time.Millisecond)
	_, addr := startProxy(t, up.ln.Addr().String())

	gone, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	if _, err := gone.Write(buildOpMsg(1, 0, 0, "insert", false)); err != nil {
		t.Fatal(err)
	}
	gone.Close() // never reads its reply

	c, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	done := make(chan struct{})
	go func() {
		roundTrip(t, c, bufio.NewReader(c), 2, "insert")
		close(done)
	}()
	select {
	case <-done:
	case <-time.After(3 * time.Second):
		t.Fatal("second write blocked: lock not released after the first client went away")
	}
}

func TestShutdownClosesClientConnections(t *testing.T) {
	up := newFakeUpstream(t, 0)
	p, addr := startProxy(t, up.ln.Addr().String())
	c, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	r := bufio.NewReader(c)
	roundTrip(t, c, r, 1, "find")

	start := time.Now()
	p.shutdown(time.Second)
	if d := time.Since(start); d > 500*time.Millisecond {
		t.Errorf("shutdown with an idle client took %s", d)
	}
	_ = c.SetReadDeadline(time.Now().Add(time.Second))
	if _, err := r.ReadByte(); err == nil {
		t.Error("client connection still open after shutdown")
	}
}

// lockFree fails the test unless a write to collection on a new connection is
// answered within a second: nothing holds that collection's lock.
func lockFree(t *testing.T, addr, collection string) {
	t.Helper()
	c, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	_ = c.SetDeadline(time.Now().Add(time.Second))
	roundTripOn(t, c, bufio.NewReader(c), 1, "update", collection)
	if t.Failed() {
		t.Fatalf("the lock on %q is still held", collection)
	}
}

// A client's next write may reach the proxy before the reply to its last one
// has been relayed; each write's locks must still be freed by its own reply.
// (One release slot per connection lost the first: that collection stayed
// locked, and every later write to it waited for ever.)
func TestWriteLocksFreedWhenTheNextWriteComesFirst(t *testing.T) {
	up := newFakeUpstream(t, 5*time.Millisecond)
	_, addr := startProxy(t, up.ln.Addr().String())
	c, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	_ = c.SetDeadline(time.Now().Add(2 * time.Second))
	for id, coll := range []string{"task_durations", "task_synergies"} {
		if _, err := c.Write(buildOpMsgOn(int32(id+1), 0, 0, "update", coll, false)); err != nil {
			t.Fatal(err)
		}
	}
	r := bufio.NewReader(c)
	for i := 0; i < 2; i++ {
		if _, err := readWireMessage(r); err != nil {
			t.Fatalf("reply %d: %v", i+1, err)
		}
	}
	lockFree(t, addr, "task_durations")
	lockFree(t, addr, "task_synergies")
}

// The statistics service writes two collections in turn on one connection; with
// the locks freed after the reply was relayed, the client's next request
// sometimes came first (here within a few hundred round trips).
func TestAlternatingWritesLeaveNoLockHeld(t *testing.T) {
	up := newFakeUpstream(t, 0)
	_, addr := startProxy(t, up.ln.Addr().String())
	c, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	r := bufio.NewReader(c)
	for i := 0; i < 5000; i++ {
		_ = c.SetDeadline(time.Now().Add(2 * time.Second))
		roundTripOn(t, c, r, int32(2*i+1), "update", "task_durations")
		roundTripOn(t, c, r, int32(2*i+2), "update", "task_synergies")
		if t.Failed() {
			t.Fatalf("a write blocked after %d rounds: a lock was left held", i)
		}
	}
	lockFree(t, addr, "task_durations")
}

// A request waiting for a lock gives up when its connection is torn down, so
// shutdown never waits for a lock another client holds.
func TestShutdownDoesNotWaitForALockedWrite(t *testing.T) {
	up := newFakeUpstream(t, 3*time.Second)
	p, addr := startProxy(t, up.ln.Addr().String())
	holder, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer holder.Close()
	if _, err := holder.Write(buildOpMsgOn(1, 0, 0, "update", "x", false)); err != nil {
		t.Fatal(err)
	}
	waiter, err := net.Dial("tcp", addr)
	if err != nil {
		t.Fatal(err)
	}
	defer waiter.Close()
	time.Sleep(50 * time.Millisecond)
	if _, err := waiter.Write(buildOpMsgOn(2, 0, 0, "update", "x", false)); err != nil {
		t.Fatal(err)
	}
	time.Sleep(50 * time.Millisecond)
	start := time.Now()
	p.shutdown(0)
	if d := time.Since(start); d > time.Second {
		t.Errorf("shutdown took %s with a write waiting for a lock", d)
	}
}
